"""Case scripts: what a case is, where cases are found, and the command line every case has.

A case (a script in ``cases/``) defines

* ``PARAMETERS``: a dict of :class:`Parameter` (default, unit, help) for every input;
* ``QUICK``: coarse overrides for smoke tests;
* ``run(out, **params) -> dict``: solves, writes its files into ``out`` and returns its
  headline numbers,

and ends with ``if __name__ == "__main__": main(sys.modules[__name__])``. :func:`main` gives
every case the same command line (``--help`` lists the parameters with units and defaults;
``--set name=value`` overrides one, its value checked against the parameter's type before
anything runs), captures the warnings a run raises, and writes ``out/summary.json`` (the
parameters, the headline numbers, the warnings in full, the files written, the wall time and
the versions). It prints one line per case.
"""

from __future__ import annotations

import argparse
import ast
import importlib.util
import json
import sys
import time
import warnings
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from types import ModuleType
from typing import Any

from fipy_seg.base.atomic import atomic_path
from fipy_seg.base.versions import versions

SUMMARY = "summary.json"


@dataclass(frozen=True)
class Parameter:
    """One input of a case.

    Attributes
    ----------
    default : object
        Default value (a number, string, tuple of numbers, bool or None).
    unit : str
        Physical unit ("m", "m^2/s", "s", "" for dimensionless).
    help : str
        What it is.
    kind : type or None
        The type values must have when the default does not say (a None default); inferred
        from the default otherwise.
    choices : tuple of str or None
        Allowed values of a string parameter.
    """

    default: Any
    unit: str = ""
    help: str = ""
    kind: type | None = None
    choices: tuple[str, ...] | None = None

    @property
    def type(self) -> type | None:
        return self.kind if self.kind is not None else (
            None if self.default is None else type(self.default))

    def describe(self) -> str:
        unit = f" [{self.unit}]" if self.unit else ""
        choices = f" (one of {', '.join(self.choices)})" if self.choices else ""
        return f"{self.help}{unit}{choices}"

    def check(self, name: str, value: Any) -> Any:
        """``value`` converted to the parameter's type; ``ValueError`` naming ``name``."""
        want = self.type
        if value is None and (self.default is None or want is None):
            return None
        problem = None
        if want is bool:
            if not isinstance(value, bool):
                problem = "True or False"
        elif want is int:
            if isinstance(value, bool) or not isinstance(value, int):
                problem = "an integer"
        elif want is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                problem = "a number"
            else:
                value = float(value)
        elif want is str:
            if not isinstance(value, str):
                problem = "a string"
            elif self.choices and value not in self.choices:
                problem = f"one of {', '.join(self.choices)}"
        elif want in (tuple, list):
            if not isinstance(value, (tuple, list)):
                problem = "a list, e.g. (1.0, 2.0)"
            else:
                value = tuple(value)
        if problem:
            raise ValueError(f"{name} must be {problem} [{self.describe()}], got {value!r}")
        return value


def defaults(module: ModuleType) -> dict[str, Any]:
    """The default value of every parameter of a case."""
    return {name: p.default for name, p in module.PARAMETERS.items()}


def case_dirs() -> list[Path]:
    """Where case scripts are looked up: ``./cases``, then the source checkout's ``cases/``."""
    here = Path(__file__).resolve().parents[2] / "cases"
    return [d for d in (Path.cwd() / "cases", here) if d.is_dir()]


def list_cases() -> list[str]:
    """Names of the case scripts found (not ``run_all``)."""
    names: list[str] = []
    for d in case_dirs():
        names += [p.stem for p in sorted(d.glob("*.py")) if p.stem != "run_all"
                  and p.stem not in names]
    return names


def find_case(name: str | PathLike) -> Path:
    """A case by name (``chute_fig3``) or by path to its script; ``LookupError`` if unknown."""
    path = Path(name)
    if path.suffix == ".py" and path.is_file():
        return path
    for d in case_dirs():
        if (d / f"{name}.py").is_file():
            return d / f"{name}.py"
    known = ", ".join(list_cases()) or "none found"
    raise LookupError(f"unknown case {str(name)!r}; known cases: {known}")


def load_case(path: str | PathLike) -> ModuleType:
    """Import a case script by name or path; ``LookupError`` if it is not a case."""
    path = find_case(path)
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    for attr in ("run", "PARAMETERS", "QUICK"):
        if not hasattr(module, attr):
            raise LookupError(f"{path} is not a case script (no {attr})")
    return module


def check_parameter(name: str, params: Mapping[str, Any]) -> None:
    """``ValueError`` if a case with these parameters has no parameter ``name``."""
    if name not in params:
        raise ValueError(f"unknown parameter {name!r}; this case takes {sorted(params)}")


def split_assignment(item: str, params: Mapping[str, Any], form: str) -> tuple[str, str]:
    """``"Gamma=100"`` -> ``("Gamma", "100")``, the name checked; ``form`` shows the expected
    shape in the error when there is no ``=``."""
    name, sep, text = item.partition("=")
    if not sep:
        raise ValueError(f"{item!r} must look like {form}")
    check_parameter(name, params)
    return name, text


def literal(text: str) -> Any:
    """A Python literal, or the text itself when it is not one (``flux`` -> ``"flux"``)."""
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def parse_overrides(items: Sequence[str], parameters: Mapping[str, Parameter]
                    ) -> dict[str, Any]:
    """``["Gamma=100", "bins=20"]`` -> ``{"Gamma": 100.0, "bins": 20}``, names and values
    checked (``ValueError`` naming the parameter)."""
    out = {}
    for item in items:
        name, text = split_assignment(item, parameters, "name=value")
        out[name] = parameters[name].check(name, literal(text))
    return out


def parameter_table(parameters: Mapping[str, Parameter]) -> str:
    """The parameters as an aligned text table: name, default, meaning with unit."""
    width = max(len(n) for n in parameters)
    rows = [f"  {name:{width}s}  {p.default!r:>22s}  {p.describe()}"
            for name, p in parameters.items()]
    return "parameters (--set name=value):\n" + "\n".join(rows)


def _warning_summary(caught: list[warnings.WarningMessage]) -> list[dict[str, Any]]:
    counts = Counter((w.category.__name__, str(w.message)) for w in caught)
    return [{"category": c, "message": m, "count": k} for (c, m), k in counts.items()]


def _files(out: Path) -> list[str]:
    return sorted(str(p.relative_to(out)) for p in out.rglob("*")
                  if p.is_file() and p.name != SUMMARY and ".partial" not in p.parts[0])


def run_case(module: ModuleType, argv: Sequence[str] | None = None,
             echo: bool = True) -> dict[str, Any]:
    """Parse a case's command line, run it, write ``summary.json``; returns the record.

    The record holds ``case``, ``parameters``, ``summary`` (what ``run`` returned),
    ``warnings`` (category, message, count), ``files`` (relative to the output folder),
    ``wall_time_s`` and ``versions``.
    """
    from fipy_seg.backends.fipy.parallel import abort_on_error, is_root

    name = Path(module.__file__).stem
    parser = argparse.ArgumentParser(prog=name, description=module.__doc__,
                                     epilog=parameter_table(module.PARAMETERS),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("out") / name,
                        help="output folder (default: out/<case>)")
    parser.add_argument("--quick", action="store_true", help="coarse settings for a smoke test")
    parser.add_argument("--set", metavar="NAME=VALUE", action="append", default=[],
                        help="override a parameter (repeatable; see the table below)")
    for suite in ("petsc", "trilinos", "scipy"):
        # FiPy reads these from sys.argv when it is imported; accepted here so that the FiPy
        # way of choosing a suite works on case scripts too.
        parser.add_argument(f"--{suite}", action="store_true",
                            help=f"FiPy's {suite} solver suite (as FIPY_SOLVERS={suite})")
    args = parser.parse_args(argv)
    params = defaults(module)
    if args.quick:
        params.update(module.QUICK)
    try:
        params.update(parse_overrides(args.set, module.PARAMETERS))
    except ValueError as err:
        # one line naming the parameter (the usage is one --help away)
        print(f"{name}: error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    start = time.perf_counter()
    with abort_on_error(), warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        args.out.mkdir(parents=True, exist_ok=True)
        summary = module.run(args.out, **params)
    record = {"case": name, "parameters": params, "summary": summary,
              "warnings": _warning_summary(caught), "files": _files(args.out),
              "wall_time_s": round(time.perf_counter() - start, 3),
              "versions": versions()}
    if is_root():
        with atomic_path(args.out / SUMMARY) as tmp:
            Path(tmp).write_text(json.dumps(record, indent=1, default=str))
        if echo:
            print(summary_line(record, args.out))
    return record


def summary_line(record: Mapping[str, Any], out: Path) -> str:
    """One line for a finished case: folder, files, time, warnings."""
    n_warn = sum(w["count"] for w in record["warnings"])
    kinds = Counter(Path(f).suffix for f in record["files"])
    files = ", ".join(f"{k} {ext.lstrip('.')}" for ext, k in sorted(kinds.items()))
    warn = (f"; {n_warn} warning{'s' * (n_warn != 1)} (details in {out / SUMMARY})"
            if n_warn else "")
    return f"{record['case']}: {record['wall_time_s']:.1f} s, wrote {out}/ ({files}){warn}"


def main(module: ModuleType, argv: Sequence[str] | None = None) -> None:
    """Entry point of a case script: ``main(sys.modules[__name__])``; exits 2 on bad input,
    1 when the run fails."""
    try:
        run_case(module, argv)
    except (ValueError, TypeError, LookupError) as err:
        print(f"{Path(module.__file__).stem}: error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
