"""Run every case of the paper at its default settings, writing results and figures to out/.

Run: python cases/run_all.py [--quick]
"""

import importlib.util
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
CASES = ["chute_fig3", "chute_fig4", "chute_fig5", "chute_fig6", "heap_tridisperse",
         "heap_bidisperse_fan2014", "cone_tridisperse", "cone_polydisperse"]


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, HERE / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else list(argv)
    for name in CASES:
        module = load(name)
        module.case_main(module.run, module.DEFAULTS, module.QUICK, name, module.__doc__, argv)


if __name__ == "__main__":
    main()
