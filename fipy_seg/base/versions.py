"""Versions of fipy_seg and what it runs on, for results and the ``fipy-seg versions`` command.

Read from the installed packages' metadata, so asking does not import FiPy: a result of a
numpy-only solver records ``solver_suite: "none (FiPy not used)"``, a FiPy run the suite
FiPy chose.
"""

from __future__ import annotations

import sys
from functools import cache
from importlib import metadata

PACKAGES = ("fipy", "numpy", "scipy", "meshio", "pyvista", "matplotlib")
NO_SUITE = "none (FiPy not used)"
"""The ``solver_suite`` a numpy-only solver records, whether or not FiPy is imported."""


def _version(package: str) -> str:
    """The installed version, or "not installed" (asked again next time: a package may be
    installed while the process runs)."""
    try:
        return _installed(package)
    except metadata.PackageNotFoundError:
        return "not installed"


@cache
def _installed(package: str) -> str:
    """A found package's version, read once: reading the metadata costs milliseconds and a
    result records it on every solve (the DEM calibrations solve hundreds)."""
    return metadata.version(package)


def solver_suite() -> str:
    """FiPy's solver suite if FiPy has been imported, else :data:`NO_SUITE`."""
    fipy = sys.modules.get("fipy")
    if fipy is None:
        return NO_SUITE
    return str(fipy.solvers.solver_suite)


def versions(packages: tuple[str, ...] = ("fipy", "numpy", "scipy")) -> dict[str, str]:
    """fipy_seg, the given packages, FiPy's solver suite and Python."""
    out = {"fipy_seg": _version("fipy_seg")}
    out.update({p: _version(p) for p in packages})
    out.update(solver_suite=solver_suite(), python=sys.version.split()[0])
    return out
