"""Quasi-2D bounded heap (paper section 2, figure 1): the flowing layer and the deposited bed.

Frame rising with the heap; x along the free surface from the inlet (0 <= x <= L), z normal
to it (-delta <= z <= 0), SI units throughout. Per class (paper eq. 2.5)

    dc_i/dt + div(u c_i) + d/dz(w_p,i c_i) = D lap c_i,   w_p,i = gammadot sum_j S_ij c_j,

with the kinematics of :func:`fipy_seg.kinematics.heap_velocity` (feed q per unit gap width)
and boundary conditions (physics.md 3):

* inlet x = 0, flux form: u c_i - D dc_i/dx = u c_feed,i (a source in the first column);
* free surface z = 0 and end wall x = L: zero flux (FiPy's default on exterior faces);
* base z = -delta: grains leave with the bulk flow w = -q/L into the static bed (an implicit
  sink in the bottom row); no percolation or diffusive flux. The bed's composition, the
  "deposit", is the concentration of the bottom cells.

Face velocities come from differences of the stream function, so the discrete flow is
divergence-free cell by cell and the inflow equals the outflow exactly: at steady state the
deposit averaged along x equals the feed, per class.
"""

from __future__ import annotations

from collections.abc import Callable

from numpy.typing import ArrayLike, NDArray

from fipy_seg.kinematics import heap_shear_rate, heap_stream_function
from fipy_seg.layer import (LayerGeometry, check_cells, check_positive, prepare,
                            solve_layer_steady, solve_layer_transient)
from fipy_seg.percolation import PercolationLaw
from fipy_seg.results import HeapResult
from fipy_seg.suite import fp

__all__ = ["HeapGeometry", "solve_steady", "solve_transient"]


class HeapGeometry(LayerGeometry):
    """Mesh and kinematics of the bounded-heap flowing layer (Grid2D, per unit gap width).

    Parameters
    ----------
    L, delta : float
        Length of the flowing layer along the surface and its depth [m].
    q : float
        Feed rate per unit gap width [m^2/s] (see :func:`fipy_seg.kinematics.heap_feed_rate`).
    k : float
        Decay constant of the exponential velocity profile (2.3: u is 10 % of the surface
        value at z = -delta).
    nx, nz : int
        Cells along and across the layer.
    """

    def __init__(self, L: float, delta: float, q: float, k: float, nx: int, nz: int) -> None:
        check_positive(L=L, delta=delta, q=q, k=k)
        check_cells(nx=nx, nz=nz)
        self.L, self.delta, self.q, self.k = float(L), float(delta), float(q), float(k)
        self.start, self.length = 0.0, self.L
        self.nx, self.nz = int(nx), int(nz)
        self.dx = self.ds
        self.mesh = (fp.Grid2D(nx=self.nx, ny=self.nz, dx=self.ds, dy=self.dz)
                     + ((0.0,), (-self.delta,)))

    def psi(self, x: NDArray, z: NDArray, rate: float = 1.0) -> NDArray:
        return heap_stream_function(x, z, rate * self.q, self.L, self.delta, self.k)

    def shear_at(self, x: NDArray, z: NDArray, rate: float = 1.0) -> NDArray:
        return heap_shear_rate(x, z, rate * self.q, self.L, self.delta, self.k)


def solve_steady(diameters: ArrayLike, feed_fractions: ArrayLike, L: float, delta: float,
                 q: float, D: float, k: float = 2.3, B: float = 0.26, nx: int = 200,
                 nz: int = 40, law: PercolationLaw | None = None, fitted: bool = True,
                 second_order: bool = True, tol: float = 1e-12) -> HeapResult:
    """Steady segregation in the flowing layer of a bounded heap (direct solve).

    Marches the steady balance along the flow column by column with Newton's method
    (:mod:`fipy_seg.steady2d`); :func:`solve_transient` run to steady state on FiPy reaches
    the same discrete solution.

    Parameters
    ----------
    diameters : array_like (n,)
        Class diameters [m].
    feed_fractions : array_like (n,)
        Volume fractions of the feed (sum 1).
    L, delta : float
        Flowing-layer length [m] (the heap width W for figure 1) and depth [m].
    q : float
        Feed rate per unit gap width [m^2/s]: mdot / (rho_b T)
        (:func:`fipy_seg.kinematics.heap_feed_rate`).
    D : float
        Diffusion coefficient [m^2/s].
    k : float
        Velocity-profile decay constant (dimensionless; 2.3).
    B : float
        Prefactor of S = B min(a_i, a_j) ln(a_i/a_j); ``law`` overrides it (S in metres).
    nx, nz : int
        Cells along and across the layer.
    fitted, second_order : bool
        Exponential fitting of the pair fluxes across the layer; linear upwind extrapolation
        along it. Either off gives first order in that direction.
    tol : float
        Bound on the last Newton update in each column.

    Returns
    -------
    HeapResult
        ``.x_over_L`` (nx,), ``.deposit`` (n, nx), ``.phi`` (n, nz, nx), diagnostics
        (Newton iterations, final residual, per-class mass balance, max |sum c - 1|).
    """
    classes, s, law = prepare(diameters, feed_fractions, D, B, law)
    geom = HeapGeometry(L, delta, q, k, nx, nz)
    params = dict(L=L, delta=delta, q=q, D=D, k=k, law=repr(law), nx=nx, nz=nz,
                  method="heap-steady-march")
    return solve_layer_steady(geom, classes, s, D, params, HeapResult, fitted, second_order,
                              tol)


def solve_transient(diameters: ArrayLike,
                    feed_fractions: ArrayLike | Callable[[float], ArrayLike], L: float,
                    delta: float, q: float, D: float, t_end: float | None, k: float = 2.3,
                    B: float = 0.26, rate: Callable[[float], float] | None = None,
                    nx: int = 200, nz: int = 40, law: PercolationLaw | None = None,
                    initial: NDArray | None = None, fitted: bool = True,
                    along: str = "linear", steady_tol: float | None = None,
                    tol: float = 1e-10, dt0: float = 1e-3, dt_max: float = 0.5,
                    record: bool = False, progress: bool | None = None,
                    checkpoint: str | None = None, checkpoint_every: int = 20,
                    resume: bool = False) -> HeapResult:
    """Transient heap on FiPy from ``initial`` (default: the feed everywhere).

    Runs to ``t_end`` [s], or with ``t_end=None`` until max |dc/dt| < ``steady_tol`` [1/s].
    ``feed_fractions`` may be a function of time t [s] returning the feed composition, and
    ``rate(t)`` a factor on q (the kinematics follow the feed quasi-steadily). ``along``
    picks the scheme along the layer (:data:`fipy_seg.problem.ALONG_SCHEMES`; "linear" is
    the scheme of :func:`solve_steady`). Other arguments as in :func:`solve_steady`;
    ``record`` keeps every step in ``history``; ``checkpoint`` and ``resume`` save the state
    on a schedule and continue from it (:func:`fipy_seg.solvers.march`).
    """
    classes, s, law = prepare(diameters, feed_fractions, D, B, law)
    geom = HeapGeometry(L, delta, q, k, nx, nz)
    params = dict(L=L, delta=delta, q=q, D=D, k=k, law=repr(law), nx=nx, nz=nz,
                  method="heap-transient")
    return solve_layer_transient(geom, classes, s, D, params, HeapResult, feed_fractions,
                                 t_end, rate, initial, fitted, along, steady_tol, tol, dt0,
                                 dt_max, record, progress, checkpoint, checkpoint_every, resume)
