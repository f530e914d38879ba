"""Run every case of the paper at its default settings, writing results and figures to out/,
with the heap of the paper's closure beside a DEM-fitted one and a heap of grains that differ
in density as well as size.

The cases run side by side, one per core (``--jobs N`` sets how many at a time; ``--jobs 1``
runs them one after another here). Each prints its lines as it finishes, then a table of
what was written where.
Run: python cases/run_all.py [--quick] [--jobs N]
"""

import argparse
import os
import sys
from pathlib import Path

from fipy_seg.apps.cases import run_cases

HERE = Path(__file__).resolve().parent
CASES = ["chute_fig3", "chute_fig4", "chute_fig5", "chute_fig6", "heap_tridisperse",
         "heap_bidisperse_fan2014", "heap_lognormal", "heap_feed_switch", "heap_closures",
         "heap_density_line", "cone_tridisperse", "cone_polydisperse", "cone_table1"]


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], add_help=True)
    parser.add_argument("--jobs", type=int, default=len(os.sched_getaffinity(0)),
                        help="cases run at a time, each in its own process (default: the "
                             "cores this process may use)")
    args, rest = parser.parse_known_args(argv)
    if args.jobs < 1:
        parser.error(f"--jobs must be at least 1, got {args.jobs}")
    print(f"{len(CASES)} cases, {min(args.jobs, len(CASES))} at a time ...", flush=True)
    records = run_cases([HERE / f"{name}.py" for name in CASES], rest, jobs=args.jobs)
    print("\nwritten:")
    for record in records:
        files = record["files"]
        kinds = sorted({Path(f).suffix.lstrip(".") for f in files})
        print(f"  out/{record['case']:26s} {len(files):3d} files ({', '.join(kinds)})")


if __name__ == "__main__":
    main()
