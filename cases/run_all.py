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


def cores() -> int:
    """The cores this process may run on (all of the machine's where that is not known)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=cores(),
                        help="cases run at a time, each in its own process (default: the "
                             "cores this process may use)")
    parser.add_argument("--out", help=argparse.SUPPRESS)
    args, rest = parser.parse_known_args(argv)
    if args.jobs < 1:
        parser.error(f"--jobs must be at least 1, got {args.jobs}")
    if args.out is not None:
        parser.error("--out would send every case into one folder; each case writes to "
                     "out/<case> (run one case elsewhere with: fipy-seg run CASE --out DIR)")
    records = run_cases([HERE / f"{name}.py" for name in CASES], rest, jobs=args.jobs)
    print("\nwritten:")
    for record in records:
        files = record["files"]
        kinds = sorted({Path(f).suffix.lstrip(".") for f in files})
        print(f"  out/{record['case']:26s} {len(files):3d} files ({', '.join(kinds)})")


if __name__ == "__main__":
    main()
