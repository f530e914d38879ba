"""Run every case of the paper at its default settings, writing results and figures to out/.

Run: python cases/run_all.py [--quick]
"""

import sys
from pathlib import Path

from fipy_seg.casekit import load_case, run_case

HERE = Path(__file__).resolve().parent
CASES = ["chute_fig3", "chute_fig4", "chute_fig5", "chute_fig6", "heap_tridisperse",
         "heap_bidisperse_fan2014", "cone_tridisperse", "cone_polydisperse"]


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else list(argv)
    for name in CASES:
        run_case(load_case(HERE / f"{name}.py"), argv)


if __name__ == "__main__":
    main()
