"""Monte-Carlo sweep of the closed loop on Dask: the command line of `usvs.analysis.sweep_cli` (also `usvs sweep`).

    python benchmarks/sweep.py --trials 10                  # 10 trials per organ x model cell
    python benchmarks/sweep.py --total 1000 --fast          # ≥ 1000 runs in all
"""

from usvs.analysis.sweep_cli import main

if __name__ == "__main__":
    raise SystemExit(main())
