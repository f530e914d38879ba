"""Run every case of the paper at its default settings, writing results and figures to out/,
with the heap of the paper's closure beside a DEM-fitted one and a heap of grains that differ
in density as well as size.

One line per case as it finishes, then a table of what was written where.
Run: python cases/run_all.py [--quick]
"""

import sys
from pathlib import Path

from fipy_seg.apps.cases import load_case, run_case

HERE = Path(__file__).resolve().parent
CASES = ["chute_fig3", "chute_fig4", "chute_fig5", "chute_fig6", "heap_tridisperse",
         "heap_bidisperse_fan2014", "heap_lognormal", "heap_feed_switch", "heap_closures",
         "heap_density_line", "cone_tridisperse", "cone_polydisperse", "cone_table1"]


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else list(argv)
    records = []
    for k, name in enumerate(CASES, 1):
        print(f"[{k}/{len(CASES)}] {name} ...", flush=True)
        records.append(run_case(load_case(HERE / f"{name}.py"), argv))
    print("\nwritten:")
    for record in records:
        files = record["files"]
        kinds = sorted({Path(f).suffix.lstrip(".") for f in files})
        print(f"  out/{record['case']:26s} {len(files):3d} files ({', '.join(kinds)})")


if __name__ == "__main__":
    main()
