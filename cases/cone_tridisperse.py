"""Conical heap: tridisperse 1, 2, 3 mm glass from a central feed into a cylindrical bin.

R = 0.5 m, feed-zone radius 3 cm, delta = 1 cm, D = 1.4e-6 m^2/s, B = 0.26, k = 2.3, and
Q = 8.7e-4 m^3/s, chosen so that near the wall the layer sees the figure 1 heap's numbers:
the equivalent planar feed Q (R - r_feed) / (pi R^2) is 5.2e-4 m^2/s over the same length, so
Pe = 2 q delta / (D L) ~ 16 and Lambda_ij = S_ij L / delta^2 = 0.84-1.33 as in figure 1.
Writes the deposit against r/R, the r-z fields, and revolved 3D VTUs of the flowing layer
and of the bed (three quarters of a turn). Runtime: about a second.
Run: python cases/cone_tridisperse.py   (writes out/cone_tridisperse/)

``--set method=transient`` solves with the FiPy transient instead (to ``t_end`` seconds, or
with ``t_end=None`` until max |dc/dt| < ``steady_tol``); that path runs under MPI, e.g.
``FIPY_SOLVERS=petsc mpirun -np 2 python cases/cone_tridisperse.py --set method=transient``
(docs/parallel.md). Only rank 0 writes files.
"""

from pathlib import Path

from fipy_seg import cone
from fipy_seg.casekit import main as case_main
from fipy_seg.casekit import solve_layer_case, write_cone_outputs
from fipy_seg.parallel import is_root

DEFAULTS = dict(diameters_mm=(1.0, 2.0, 3.0), feed=(1 / 3, 1 / 3, 1 / 3), R=0.5, r_feed=0.03,
                delta=0.01, Q=8.7e-4, D=1.4e-6, B=0.26, k=2.3, nr=200, nz=40, segments=48,
                method="steady", t_end=None, steady_tol=1e-6)
QUICK = dict(nr=50, nz=10, segments=12)


def run(out: Path, diameters_mm, feed, R, r_feed, delta, Q, D, B, k, nr, nz, segments, method,
        t_end, steady_tol) -> dict:
    args = dict(diameters=[a * 1e-3 for a in diameters_mm], feed_fractions=feed, R=R,
                r_feed=r_feed, delta=delta, Q=Q, D=D, k=k, B=B, nr=nr, nz=nz)
    result = solve_layer_case(cone, method, t_end, steady_tol, **args)
    if not is_root():
        return {}
    return write_cone_outputs(result, out, segments)


if __name__ == "__main__":
    case_main(run, DEFAULTS, QUICK, "cone_tridisperse", __doc__)
