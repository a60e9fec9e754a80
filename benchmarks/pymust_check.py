"""The B-mode model against PyMUST's SIMUS: point-scatterer widths at 1.5, 3 and 4.5 cm, speckle statistics.

    pip install 'usvs[validate]'        # pymust, an optional extra
    python benchmarks/pymust_check.py [--setup focus_m=0.02 ...] [--usvs bandwidth=0.6 ...] [--name NAME]
                                      [--figure docs/pymust_check.png] [--results DIR] [--fresh]

Both models image the same targets with PyMUST's L11-5v probe (7.6 MHz) and the same transmit (64-element
aperture, focus 3 cm, receive f/1.5): the −6 dB FWHM of each point's envelope, lateral and axial, goal
within 20 %; envelope SNR (Rayleigh 1.91) and speckle cell (autocovariance half-maximum widths) in a 6 × 3
mm region at the focus. PyMUST takes minutes (SIMUS, 2-D): its images are cached in the results folder
(pymust_check_cache_<digest of the setup>.npz, reused while the setup is unchanged; --fresh recomputes
them). `--setup NAME=VALUE` changes the probe's transmit or the grids (`ScanSetup`; the usvs side follows
the transmit); `--usvs NAME=VALUE` sets a `BmodeParams` field of the usvs side. Writes <name>.json and
<name>.png in the results folder (and the figure to --figure if given).
The measurements are `usvs.analysis.pymust_check`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from usvs.analysis.pymust_check import ScanSetup, cache_name, figure, print_report, run_check
from usvs.analysis.timing import add_results_option, results_dir, write_results


def parse_overrides(items: list[str], option: str) -> dict:
    """NAME=VALUE strings → {NAME: int, float or bool}."""
    overrides = {}
    for item in items:
        name, _, value = item.partition("=")
        if not value:
            raise SystemExit(f"{option} {item}: expected NAME=VALUE")
        if value.lower() in ("true", "false"):
            overrides[name] = value.lower() == "true"
        else:
            overrides[name] = int(value) if value.lstrip("-").isdigit() else float(value)
    return overrides


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--usvs", action="append", default=[], metavar="NAME=VALUE",
                        help="a BmodeParams field of the usvs side (repeatable)")
    parser.add_argument("--setup", action="append", default=[], metavar="NAME=VALUE",
                        help="a ScanSetup field (probe transmit, grids; e.g. focus_m=0.02, elements=48; repeatable)")
    parser.add_argument("--figure", type=Path, help="also write the figure here (e.g. docs/pymust_check.png)")
    parser.add_argument("--fresh", action="store_true", help="recompute PyMUST's images (ignore the cache)")
    parser.add_argument("--seed", type=int, default=0, help="speckle seed (default 0)")
    parser.add_argument("--name", default="pymust_check", help="name of the JSON and PNG outputs")
    add_results_option(parser)
    args = parser.parse_args()
    out = results_dir(args.results)
    try:
        setup = ScanSetup(**parse_overrides(args.setup, "--setup"))
    except TypeError as err:
        raise SystemExit(f"--setup: {err}") from err
    cache = out / cache_name(setup, args.seed)
    if args.fresh and cache.exists():
        cache.unlink()
    results, images = run_check(setup, parse_overrides(args.usvs, "--usvs"), args.seed, cache)
    print_report(results)
    for path in [out / f"{args.name}.png"] + ([args.figure] if args.figure else []):
        figure(results, images, path)
        print("wrote", path)
    print("wrote", write_results(args.name, results, args.results))


if __name__ == "__main__":
    main()
