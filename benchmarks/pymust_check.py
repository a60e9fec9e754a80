"""The B-mode model against PyMUST's SIMUS: point-scatterer widths at 1.5, 3 and 4.5 cm, speckle statistics.

    pip install 'usvs[validate]'        # pymust, an optional extra
    python benchmarks/pymust_check.py [--usvs psf_lateral_m=0.00013 ...] [--figure docs/pymust_check.png]
                                      [--results DIR] [--fresh]

Both models image the same targets with PyMUST's L11-5v probe (7.6 MHz) and the same transmit (64-element
aperture, focus 3 cm, receive f/1.5): the −6 dB FWHM of each point's envelope, lateral and axial, goal
within 20 %; envelope SNR (Rayleigh 1.91) and speckle cell (autocovariance half-maximum widths) in a 6 × 3
mm region at the focus. PyMUST takes minutes (SIMUS, 2-D): its images are cached in the results folder
(pymust_check_pymust.npz, reused while the setup is unchanged; --fresh recomputes them). `--usvs
NAME=VALUE` sets a `BmodeParams` field of the usvs side. Writes pymust_check.json and pymust_check.png in
the results folder (and the figure to --figure if given). The measurements are `usvs.analysis.pymust_check`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from usvs.analysis.pymust_check import ScanSetup, figure, print_report, run_check
from usvs.analysis.timing import add_results_option, results_dir, write_results


def parse_overrides(items: list[str]) -> dict:
    """NAME=VALUE strings → {NAME: float or bool}."""
    overrides = {}
    for item in items:
        name, _, value = item.partition("=")
        if not value:
            raise SystemExit(f"--usvs {item}: expected NAME=VALUE")
        overrides[name] = value.lower() == "true" if value.lower() in ("true", "false") else float(value)
    return overrides


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--usvs", action="append", default=[], metavar="NAME=VALUE",
                        help="a BmodeParams field of the usvs side (repeatable)")
    parser.add_argument("--figure", type=Path, help="also write the figure here (e.g. docs/pymust_check.png)")
    parser.add_argument("--fresh", action="store_true", help="recompute PyMUST's images (ignore the cache)")
    parser.add_argument("--seed", type=int, default=0, help="speckle seed (default 0)")
    parser.add_argument("--name", default="pymust_check", help="name of the JSON and PNG outputs")
    add_results_option(parser)
    args = parser.parse_args()
    out = results_dir(args.results)
    cache = out / "pymust_check_pymust.npz"
    if args.fresh and cache.exists():
        cache.unlink()
    results, images = run_check(ScanSetup(), parse_overrides(args.usvs), args.seed, cache)
    print_report(results)
    for path in [out / f"{args.name}.png"] + ([args.figure] if args.figure else []):
        figure(results, images, path)
        print("wrote", path)
    print("wrote", write_results(args.name, results, args.results))


if __name__ == "__main__":
    main()
