"""Bounded heap: kinematics, the bounded scheme, the steady march and both transient engines.

References: the exact discrete balances of the scheme (conservation, the deposit averaged
along x equals the feed at steady state), the kinematics of docs/model.md, a 4x finer grid of
the same scheme (convergence), and the two engines against each other; for the closures, the
numbers the release before them gave and ConstantB (the paper's path).
"""

import re
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import observed_order

from fipy_seg import heap
from fipy_seg.apps import accuracy
from fipy_seg.base.paper import FIGURE1_FEED, FIGURE1_HEAP, FIGURE1_MIXTURE
from fipy_seg.physics.closures import (
    ClosureWarning,
    ConstantB,
    ConstantDiffusion,
    JingInertial,
    ShearDiffusion,
    TabulatedB,
)
from fipy_seg.physics.kinematics import heap_feed_rate, heap_shear_rate, heap_velocity
from fipy_seg.physics.percolation import LogRatioLaw, PercolationWarning

FIG1 = FIGURE1_HEAP
A = np.array(FIGURE1_MIXTURE["diameters"])
THIRDS = [1 / 3] * 3


def test_feed_rate_of_figure_1():
    """q = mdot / (rho_b T) against the paper's 5.2e-4 m^2/s (closed form; exact for these
    numbers: measured 2.1e-16 relative)."""
    assert heap_feed_rate(**FIGURE1_FEED) == pytest.approx(FIG1["q"], rel=1e-14, abs=0)


def test_face_fluxes_are_divergence_free_and_match_the_kinematics():
    """The discrete balances are exact (fluxes from the stream function: divergence measured
    0 relative to max qx, inflow and outflow 0 from q); the face-averaged velocity against
    the point kinematics (independent closed form) differs by 1.5e-3 relative on this grid."""
    g = heap.HeapGeometry(FIG1["L"], FIG1["delta"], FIG1["q"], 2.3, 30, 12)
    f = g.fluxes()
    assert f.divergence() < 1e-13
    assert f.qx[0].sum() == pytest.approx(FIG1["q"], rel=1e-14, abs=0)       # all of q enters
    assert -f.qz[:, 0].sum() == pytest.approx(FIG1["q"], rel=1e-14, abs=0)   # leaves at the base
    assert np.all(f.qx >= 0) and np.all(f.qx[-1] == 0) and np.all(f.qz[:, -1] == 0)
    # face-averaged velocities approach the point kinematics at the face centres
    u, _ = heap_velocity(g.edges[1:-1, None], g.z[None, :], FIG1["q"], FIG1["L"], FIG1["delta"])
    np.testing.assert_allclose(f.qx[1:-1] / g.heights, u, rtol=2e-3)


@pytest.fixture(scope="module")
def default_steady():
    return heap.solve_steady(A, THIRDS, **FIG1)


def test_steady_outputs_and_invariants(default_steady):
    r = default_steady
    columns, rows = r.grid.shape[1], r.grid.shape[0]
    assert r.x_over_L.shape == (columns,) and r.deposit.shape == (3, columns)
    assert r.phi.shape == (3, rows, columns)
    # at steady state the deposit averaged along x is the feed (uniform base outflow q/L);
    # a conservation law, exact for the scheme to the Newton tolerance: measured 7.8e-16
    np.testing.assert_allclose(r.deposit_average(), 1 / 3, rtol=0, atol=1e-14)
    assert max(abs(m) for m in r.diagnostics["mass_balance"]) < 3e-14   # measured 3.3e-15
    np.testing.assert_allclose(r.phi.sum(axis=0), 1.0, rtol=0, atol=1e-12)  # measured 2.3e-13
    assert r.phi.min() >= 0 and r.phi.max() <= 1 and r.diagnostics["bounded"]
    assert r.diagnostics["residual"] <= 1e-11                          # the Newton tolerance
    assert r.deposition_rate == pytest.approx(FIG1["q"] / FIG1["L"], rel=1e-14, abs=0)


def test_automatic_grading_starts_at_the_inlet_sublayer_thickness(default_steady):
    """The first cell is l = D / (max|S| gammadot) with gammadot the shear at the inlet's
    free surface (the kinematics of docs/model.md, computed here independently); cells grow
    by 1.2 up to the bulk spacings L/200 and delta/40, refined at the inlet, the base and
    the surface, and no cell is coarser than the uniform grid's."""
    r = default_steady
    s_max = 0.26 * A[0] * np.log(A[2] / A[0])
    shear = heap_shear_rate(np.array(0.0), np.array(0.0), FIG1["q"], FIG1["L"], FIG1["delta"])
    first = FIG1["D"] / (s_max * float(shear))
    # closed forms, met to round-off (measured 0, 1.9e-16, 4.1e-15 and 1.2e-15 relative)
    assert r.parameters["first_cell"] == pytest.approx(first, rel=1e-14, abs=0)
    dx, dz = r.grid.widths(0), r.grid.widths(1)
    assert dx[0] == pytest.approx(first, rel=1e-14, abs=0)
    assert dx.max() <= FIG1["L"] / 200 * (1 + 1e-12)
    np.testing.assert_allclose(dx[1:4] / dx[:3], 1.2, rtol=1e-14)
    assert dz[0] == pytest.approx(first, rel=4e-14, abs=0)
    assert dz[-1] == pytest.approx(first, rel=4e-14, abs=0)
    assert dz.max() <= FIG1["delta"] / 40 * (1 + 1e-12)
    assert dx.sum() == pytest.approx(FIG1["L"], rel=1e-14, abs=0)
    uniform = heap.solve_steady(A, THIRDS, **FIG1, nx=50, nz=10, grading="uniform")
    assert uniform.grid.shape == (10, 50) and uniform.parameters["first_cell"] is None


# the largest overshoot of 1, error of the sum of the classes, and mass balance measured:
# 3.5e-13, 1.2e-12, 3.4e-11 | 3.4e-12, 5.1e-11, 2.6e-11 | none, 1.0e-13, 1.0e-10 |
# 7.0e-13, 2.6e-11, 4.4e-12
@pytest.mark.parametrize("D, nx, nz, over, total, balance", [
    (1e-7, 200, 40, 3e-12, 1e-11, 1e-10),
    (1e-9, 200, 40, 3e-11, 5e-10, 1e-10),
    (1.4e-6, 12, 4, 0.0, 1e-12, 3e-10),
    (1e-9, 12, 4, 7e-12, 3e-10, 5e-11)])
def test_bounded_at_any_diffusivity_and_grid(D, nx, nz, over, total, balance):
    """The scheme's M-matrix property: no undershoot or overshoot (the unbounded central
    mean flow of the earlier scheme gave -0.011..1.011 at D = 1e-7, -0.047 at 1e-9); what
    is left is the Newton tolerance (1e-11 relative per cell), in the overshoot, the sum of
    the classes and the mass balance (a conservation law), each within 10x of what each
    case measures (the comment above)."""
    r = heap.solve_steady(A[:2], [0.5, 0.5], **{**FIG1, "D": D}, nx=nx, nz=nz)
    assert r.phi.min() >= 0.0
    assert r.phi.max() <= 1.0 + over and r.diagnostics["bounded"]
    np.testing.assert_allclose(r.phi.sum(axis=0), 1.0, rtol=0, atol=total)
    assert max(abs(m) for m in r.diagnostics["mass_balance"]) < balance


def _centroids(r):
    return (r.deposit * r.x_over_L).sum(axis=1) / r.deposit.sum(axis=1)


def test_small_upstream_large_downstream_and_sharper_with_less_diffusion(default_steady):
    xc = _centroids(default_steady)
    assert xc[0] < xc[1] < xc[2]
    spreads = []
    for d in (2.8e-6, 1.4e-6, 0.7e-6):
        r = heap.solve_steady(A, THIRDS, **{**FIG1, "D": d}, nx=100, nz=20)
        c = _centroids(r)
        spreads.append(c[2] - c[0])
    assert spreads[0] < spreads[1] < spreads[2]


def test_no_percolation_steady_is_the_feed():
    """Closed form: the feed everywhere (measured 0)."""
    r = heap.solve_steady(A, [0.2, 0.3, 0.5], **FIG1, B=0.0, nx=50, nz=10)
    np.testing.assert_allclose(r.phi, np.array([0.2, 0.3, 0.5])[:, None, None] * np.ones((10, 50)),
                               rtol=0, atol=1e-14)


def test_uniform_grids_converge_at_second_order():
    """Deposit profiles on 3 uniform grids against a 4x finer uniform grid of the same
    scheme, x/L in [0.02, 0.98]: measured errors 0.101, 0.028, 0.0073 (order 1.90)."""
    xs = np.linspace(0.02, 0.98, 97)

    def deposit(nx, nz):
        r = heap.solve_steady(A, THIRDS, **FIG1, nx=nx, nz=nz, grading="uniform")
        return np.array([np.interp(xs, r.x_over_L, d) for d in r.deposit])

    grids = [(50, 10), (100, 20), (200, 40)]
    sols = [deposit(*g) for g in grids]
    ref = deposit(800, 160)
    errors = [np.abs(d - ref).max() for d in sols]
    assert observed_order([g[0] for g in grids], errors) > 1.7, errors
    assert 0.004 < errors[2] < 0.012, errors


def test_default_grid_meets_the_accuracy_target():
    """The default (graded) grid against its own cells split 2x and 4x, compared as column
    averages (fipy_seg.apps.accuracy; same scheme refined): deposit error below 0.01 near the
    feed and away (measured 5.6e-3 and 6.5e-3), second order away from it (measured 1.88),
    about first order in the inlet corner (0.80; docs/verification.md)."""
    s = accuracy.study("heap-3")
    assert s.error_near < 0.01 and s.error_away < 0.01, s
    assert s.error_near > 1e-3 and s.error_away > 1e-3, s      # a regression shows
    assert s.order_away > 1.6 and 0.5 < s.order_near < 1.5, s


def test_first_order_along_the_flow_is_worse():
    """Against 800 x 40 cells of the same scheme (not independent), 200 x 40 cells: the
    first-order error (1.3e-2) is 37x the second-order one (3.6e-4)."""
    fine = heap.solve_steady(A, THIRDS, **FIG1, nx=800, nz=40)
    xs = np.linspace(0.02, 0.98, 97)

    def err(r):
        return max(np.abs(np.interp(xs, r.x_over_L, d) - np.interp(xs, fine.x_over_L, f)).max()
                   for d, f in zip(r.deposit, fine.deposit))

    second = heap.solve_steady(A, THIRDS, **FIG1, nx=200, nz=40)
    first = heap.solve_steady(A, THIRDS, **FIG1, nx=200, nz=40, along="upwind")
    assert err(first) > 10 * err(second), (err(first), err(second))


def test_krylov_and_direct_column_solvers_solve_the_same_equations():
    d = np.linspace(1e-3, 3e-3, 8)
    f = np.full(8, 1 / 8)
    direct = heap.solve_steady(d, f, **FIG1, nx=40, nz=10, method="direct")
    krylov = heap.solve_steady(d, f, **FIG1, nx=40, nz=10, method="krylov")
    # each column to a scaled Newton residual of 1e-11 (not independent: the same equations):
    # measured 1.2e-10 apart
    np.testing.assert_allclose(krylov.phi, direct.phi, rtol=0, atol=1e-9)
    assert krylov.parameters["column_solver"] == "krylov"


def test_the_march_guesses_each_column_from_the_columns_before_it(default_steady):
    """The columns' Newton solves start from the polynomial through five upstream columns
    or the line through two, whichever guessed the column before better (not an accuracy
    test: the steps the march takes). Measured: the figure-1 heap 237 Newton steps (the line
    alone 414); two classes at D = 1e-9 on 12 x 4, whose front moves across the layer, 175
    (the line alone 174, the polynomial alone 409)."""
    assert default_steady.diagnostics["newton_iterations"] <= 260
    sharp = heap.solve_steady(A[:2], [0.5, 0.5], **{**FIG1, "D": 1e-9}, nx=12, nz=4)
    assert sharp.diagnostics["newton_iterations"] <= 200


def test_graded_grid_conserves_and_converges():
    """A grid of the user's own widths, graded towards the inlet (growing geometrically),
    keeps every balance exact (to the Newton tolerance: the deposit averaged along x is the
    feed to 1.6e-11 on 40 columns, 5.8e-14 on 80), and converges at second order to the fine
    uniform solution of the same scheme (measured errors 0.108, 0.029: ratio 3.7)."""
    fine = heap.solve_steady(A, THIRDS, **FIG1, nx=800, nz=80, grading="uniform")
    xs = np.linspace(0.02, 0.98, 49)
    errors = []
    for cells, balance in ((40, 1e-10), (80, 5e-13)):
        widths = np.geomspace(1.0, 8.0, cells)
        widths *= FIG1["L"] / widths.sum()
        r = heap.solve_steady(A, THIRDS, **FIG1, widths=widths, nz=cells // 4,
                              grading="uniform")
        np.testing.assert_allclose(r.deposit_average(), 1 / 3, rtol=0, atol=balance)
        np.testing.assert_allclose(r.grid.widths(0), widths, rtol=1e-14)  # measured 2.4e-15
        errors.append(max(np.abs(np.interp(xs, r.x_over_L, a)
                                 - np.interp(xs, fine.x_over_L, b)).max()
                          for a, b in zip(r.deposit, fine.deposit)))
    assert errors[1] < errors[0] / 3, errors


# -- transients ----------------------------------------------------------------------------

SMALL = dict(**FIG1, nx=24, nz=6)


def test_the_transient_reaches_the_direct_steady_state():
    """Same discrete equations at both ends (not independent), the stages solved to 1e-10
    (the default derived from rtol and atol is 1e-8): measured 8.3e-10 apart (steady
    residual 1e-9 1/s); the deposit averaged along x is the feed (a conservation law
    at steady state) to 3.3e-11."""
    steady = heap.solve_steady(A, [0.2, 0.3, 0.5], **SMALL)
    tr = heap.solve_transient(A, [0.2, 0.3, 0.5], **SMALL, t_end=None, steady_tol=1e-9,
                              tol=1e-10, progress=False)
    assert tr.diagnostics["steady"]
    np.testing.assert_allclose(tr.phi, steady.phi, rtol=0, atol=5e-9)
    np.testing.assert_allclose(tr.deposit_average(), [0.2, 0.3, 0.5], rtol=0, atol=3e-10)


@pytest.mark.fipy
@pytest.mark.slow
def test_the_fipy_engine_reaches_the_same_steady_state():
    """To steady state on FiPy: the direct solve's (on 24 x 6 equal cells: the graded grid
    of SMALL, 46 x 23, takes the sweeps ten times longer; the one-step test covers it).
    The same discrete equations (not independent): measured 3.8e-9 apart."""
    grid = {**SMALL, "grading": "uniform"}
    steady = heap.solve_steady(A, [0.2, 0.3, 0.5], **grid)
    fipy = heap.solve_transient(A, [0.2, 0.3, 0.5], **grid, t_end=None, steady_tol=1e-9,
                                engine="fipy", dt_max=50.0, progress=False)
    np.testing.assert_allclose(fipy.phi, steady.phi, rtol=0, atol=1e-8)


def test_no_percolation_keeps_the_feed_everywhere():
    """Closed form: the feed everywhere (measured 0)."""
    r = heap.solve_transient(A, [0.2, 0.3, 0.5], **FIG1, t_end=0.2, nx=12, nz=4, B=0.0,
                             progress=False)
    np.testing.assert_allclose(r.phi, np.array([0.2, 0.3, 0.5])[:, None, None] * np.ones((4, 12)),
                               rtol=0, atol=1e-14)


def _switch(t):
    return [0.6, 0.3, 0.1] if t < 1.0 else [0.1, 0.3, 0.6]


@pytest.fixture(scope="module")
def switching():
    return heap.solve_transient(A, _switch, **SMALL, t_end=6.0, breakpoints=(1.0,),
                                output_every=0.5, record=True, progress=False)


def test_bed_volume_plus_inventory_change_is_what_was_fed(switching):
    """A conservation law per class, exact for the TR-BDF2 steps (measured 1.1e-15
    relative); what was fed is the exact integral of q times the feed (closed form, the
    switch at t = 1 s landing on a step: measured 4.6e-16)."""
    d = switching.diagnostics
    fed = np.array(d["fed_volume"])
    expect = FIG1["q"] * (1.0 * np.array(_switch(0)) + 5.0 * np.array(_switch(2)))
    np.testing.assert_allclose(fed, expect, rtol=1e-14)
    assert max(abs(e) for e in d["conservation_error"]) < 1e-14
    # the same balance from the result's own bed and fields
    volume = switching.grid.volumes.reshape(switching.phi.shape[1:])
    inventory = (switching.phi * volume).sum(axis=(1, 2))
    initial = np.array(_switch(0)) * volume.sum()
    np.testing.assert_allclose(switching.bed.volume(switching.base_measure) + inventory - initial,
                               fed, rtol=2e-14)                     # measured 1.9e-15


def test_the_bed_follows_the_kinematics_and_shows_the_new_blend(switching):
    bed = switching.bed
    columns = switching.grid.shape[1]
    assert bed.phi.shape == (3, 12, columns) and bed.thickness.shape == (12, columns)
    np.testing.assert_allclose(np.diff(bed.time), 0.5, rtol=1e-14)         # measured 0
    # the heap rises at q/L everywhere (the kinematics, closed form): each layer is
    # (q/L) 0.5 s thick, measured 7.6e-14 relative
    np.testing.assert_allclose(bed.thickness, FIG1["q"] / FIG1["L"] * 0.5, rtol=5e-13)
    np.testing.assert_allclose(bed.phi.sum(axis=0), 1.0, rtol=0, atol=1e-14)  # 2.2e-16
    assert bed.phi.min() >= 0
    assert np.all(np.diff(bed.height) > 0)
    # the coarse blend fed after t = 1 s reaches the upper layers near the inlet first
    # (measured: 0.48 more coarse, 0.51 fewer fines)
    near = slice(0, 6)
    early, late = bed.phi[:, :2, near].mean(axis=(1, 2)), bed.phi[:, -2:, near].mean(axis=(1, 2))
    assert late[2] > early[2] + 0.15 and late[0] < early[0] - 0.15


def test_time_series_is_streamed_while_the_run_goes(tmp_path):
    from fipy_seg.results.pvd import read_pvd

    r = heap.solve_transient(A, THIRDS, **SMALL, t_end=1.0, output_every=0.25,
                             series=tmp_path / "run", progress=False)
    frames = read_pvd(tmp_path / "run.pvd")
    np.testing.assert_allclose([t for t, _ in frames], [0, 0.25, 0.5, 0.75, 1.0], rtol=1e-14)
    assert all(f.exists() for _, f in frames)
    assert r.diagnostics["series"].endswith("run.pvd")


BAD_HEAP = [
    (dict(L=0.0), ValueError, "L must be a finite number > 0"),
    (dict(delta=-1.0), ValueError, "delta must be"),
    (dict(q=np.nan), ValueError, "q must be a finite number"),
    (dict(q="fast"), TypeError, "q must be a number"),
    (dict(D=0.0), ValueError, "D must be a finite number > 0"),
    (dict(D=None), TypeError, "D must be a number"),
    (dict(k=0.0), ValueError, "k must be"),
    (dict(nx=2), ValueError, "nx must be an integer >= 4"),
    (dict(nz=4.5), TypeError, "nz must be an integer"),
    (dict(feed_fractions=[0.5, 0.6, 0.1]), ValueError, "feed_fractions must sum to 1"),
    (dict(feed_fractions=[0.5, 0.5]), ValueError, "one entry per class"),
    (dict(widths=[0.1, 0.1, 0.1, 0.1]), ValueError,
     "widths must add up to the layer length L 0.467 m, got 0.4 m"),
    (dict(method="lu"), ValueError, "method must be one of"),
]
"""Bad heap problems, each refused by HeapProblem with its full message."""


@pytest.mark.parametrize("kwargs, error, match", BAD_HEAP)
def test_bad_input(kwargs, error, match):
    args = dict(diameters=A, feed_fractions=THIRDS, **FIG1)
    args.update(kwargs)
    with pytest.raises(error, match=match):
        heap.solve_steady(**args)


@pytest.mark.parametrize("kwargs, error, match", [BAD_HEAP[i] for i in (0, 4, 9, 12)])
def test_bad_input_reaches_the_problem_from_the_transient(kwargs, error, match):
    """solve_transient hands the problem's arguments on to the same HeapProblem: a geometry
    number, D, the mixture and a choice (the others take the same route)."""
    args = dict(diameters=A, feed_fractions=THIRDS, **FIG1)
    args.update(kwargs)
    with pytest.raises(error, match=match):
        heap.solve_transient(**args, t_end=1.0)


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(t_end=0.0), ValueError, "t_end must be a finite number > 0"),
    (dict(t_end=-1.0), ValueError, "t_end must be a finite number > 0"),
    (dict(t_end=np.inf), ValueError, "t_end must be a finite number"),
    (dict(t_end=None), ValueError, "give t_end"),
    (dict(t_end=None, steady_tol=0.0), ValueError, "steady_tol must be a finite number > 0"),
    (dict(t_end=1.0, checkpoint_every=0), ValueError, "checkpoint_every must be an integer >= 1"),
    (dict(t_end=1.0, engine="gpu"), ValueError, "engine must be one of"),
    (dict(t_end=1.0, grading="uniform", initial=np.full((3, 6, 24), 0.6)), ValueError,
     "summing to 1"),
    (dict(t_end=1.0, initial=np.ones(5)), ValueError, "initial must hold"),
    (dict(t_end=1.0, along="van_leer"), ValueError, "along must be one of"),
    (dict(t_end=1.0, dt_mx=0.1), TypeError, "unknown argument dt_mx"),
])
def test_bad_transient_input(kwargs, error, match):
    with pytest.raises(error, match=match):
        heap.solve_transient(A, THIRDS, **SMALL, progress=False, **kwargs)


def test_deposit_statistics_csv_and_their_meaning(tmp_path, default_steady):
    """Small grains deposit near the inlet and large ones at the end wall: d10, d50, d90 and
    d32 of the deposit rise along x (ordered d10 <= d50 <= d90); with no percolation the
    deposit is the feed (segregation index 0, d50 = the feed's 2 mm)."""
    from fipy_seg.results.storage import write_deposit_csv

    st = default_steady.deposit_statistics
    assert np.all(st.d10 <= st.d50) and np.all(st.d50 <= st.d90)
    x = default_steady.x_over_L
    assert st.d50[x < 0.2].min() == 1e-3 and st.d50[-1] == 3e-3
    assert st.d32[-1] > 1.5 * st.d32[x < 0.2].min() and st.segregation_index.max() > 0.5
    mixed = heap.solve_steady(A, THIRDS, **FIG1, B=0.0, nx=20, nz=5)
    # closed forms, measured 0
    np.testing.assert_allclose(mixed.deposit_statistics.segregation_index, 0.0, atol=1e-14)
    np.testing.assert_allclose(mixed.deposit_statistics.d50, 2e-3, rtol=1e-14)
    path = write_deposit_csv(default_steady, tmp_path / "deposit.csv")
    table = np.genfromtxt(path, delimiter=",", names=True)
    for name in ("d10_mm", "d50_mm", "d90_mm", "d32_mm", "d_mean_mm", "segregation_index",
                 "c_1mm"):
        assert name in table.dtype.names
    # the CSV's 10 significant digits: measured 4.2e-10
    np.testing.assert_allclose(table["d32_mm"], 1e3 * st.d32, rtol=1e-9)


# -- closures ------------------------------------------------------------------------------

FLOW = {k: v for k, v in FIG1.items() if k != "D"}
DEM_B = TabulatedB([0.26, 0.41, 0.66], [0.091, 0.063, 0.039])    # docs/dem.md
FLAT_B = TabulatedB([1e-4, 10.0], [0.26, 0.26])                  # uniform by construction


def test_the_paper_closures_give_the_numbers_of_the_release_before_them(default_steady):
    """The default closures (ConstantB(0.26), a constant D), by keyword or as objects, against
    the figure-1 heap's deposit as the release before the closures computed it (recorded to
    17 digits; 0 apart, bit for bit, until the march's columns started from a better guess:
    since then 5.4e-11 apart, both solutions within the columns' Newton tolerance)."""
    before = [[0.341735796226817, 0.7438447097037522, 0.18941593109655086,
               0.0006918972622482189, 1.8862449992009814e-05],
              [0.333791925842007, 0.21271672020524207, 0.7416514391150295,
               0.06943044889769305, 0.005093943412237844],
              [0.32447227793100275, 0.04343857009100193, 0.0689326297884187,
               0.9298776538400594, 0.9948871941377702]]
    columns = [0, 60, 120, 180, 210]
    np.testing.assert_allclose(default_steady.deposit[:, columns], before, rtol=0, atol=5e-10)
    objects = heap.solve_steady(A, THIRDS, **FLOW, diffusion=ConstantDiffusion(FIG1["D"]),
                                segregation=ConstantB(0.26))
    np.testing.assert_array_equal(objects.phi, default_steady.phi)
    assert default_steady.parameters["segregation"] == "ConstantB(B=0.26)"
    assert default_steady.parameters["D"] == FIG1["D"]


def test_a_transient_with_the_paper_closures_is_unchanged():
    """12 x 4 cells, a switch at 0.25 s and the rate halved at 0.4 s: against the release
    before the closures (recorded to 17 digits with the stages solved to 1e-10, the
    default then, as ``settle=0`` solves every stage now; measured 0 apart until the stages
    started from predictions, 9.6e-12 since: a Newton solve from another guess, within its
    tolerance)."""
    before = [[0.5942624283120173, 0.6216915351092231, 0.6019983470857614],
              [0.27947635643977387, 0.2882833663545105, 0.2989449468348698],
              [0.12626121524821124, 0.09002509853626432, 0.0990567060793686]]
    r = heap.solve_transient(A, lambda t: [0.6, 0.3, 0.1] if t < 0.25 else [0.1, 0.3, 0.6],
                             **FIG1, nx=12, nz=4, grading="uniform", t_end=0.5,
                             breakpoints=(0.25,), rate=lambda t: 1.0 if t < 0.4 else 0.5,
                             tol=1e-10, settle=0.0, progress=False)
    np.testing.assert_allclose(r.phi[:, 0, [0, 6, 11]], before, rtol=0, atol=1e-10)


def test_a_uniform_tabulated_b_is_constant_b():
    """B(I) = 0.26 at every I enters as a factor 0.26 on each face's shear rate instead of
    the prefactor of S: the same equations, other round-off (reference: ConstantB). Steady
    on the graded figure-1 heap, measured 9.6e-14 apart; the 22-class Krylov path, 2.4e-14;
    a transient with a feed switch, 4.4e-16 (the same steps)."""
    kw = dict(nx=40, nz=10)
    steady = heap.solve_steady(A, [0.2, 0.3, 0.5], **FIG1, **kw)
    flat = heap.solve_steady(A, [0.2, 0.3, 0.5], **FIG1, **kw, segregation=FLAT_B)
    np.testing.assert_allclose(flat.phi, steady.phi, rtol=0, atol=1e-12)
    assert flat.parameters["first_cell"] == pytest.approx(steady.parameters["first_cell"],
                                                          rel=1e-15)
    d, f = np.linspace(1e-3, 3e-3, 22), np.full(22, 1 / 22)
    krylov = heap.solve_steady(d, f, **FIG1, nx=30, nz=8, method="krylov")
    flat = heap.solve_steady(d, f, **FIG1, nx=30, nz=8, method="krylov", segregation=FLAT_B)
    assert flat.parameters["column_solver"] == "krylov"
    np.testing.assert_allclose(flat.phi, krylov.phi, rtol=0, atol=2e-13)
    run = dict(**FIG1, nx=12, nz=4, grading="uniform", t_end=0.5, breakpoints=(0.25,),
               progress=False)

    def switch(t):
        return [0.6, 0.3, 0.1] if t < 0.25 else [0.1, 0.3, 0.6]

    ref = heap.solve_transient(A, switch, **run)
    with pytest.warns(ClosureWarning, match="TabulatedB and ConstantDiffusion"):
        flat = heap.solve_transient(A, switch, **run, segregation=FLAT_B)
    assert flat.diagnostics["steps"] == ref.diagnostics["steps"]
    np.testing.assert_allclose(flat.phi, ref.phi, rtol=0, atol=4e-15)


@pytest.fixture(scope="module")
def dem_closures():
    """The figure-1 heap with D = C gammadot dbar^2 and the DEM's B(I) (its range warning is
    tested on its own)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PercolationWarning)
        return heap.solve_steady(A, THIRDS, **FLOW, nx=50, nz=10, diffusion=ShearDiffusion(),
                                 segregation=DEM_B)


def test_a_varying_b_changes_the_deposit_and_keeps_the_invariants(dem_closures):
    """The DEM's B(I) (0.091..0.039, a third of the paper's 0.26 or less) and D following the
    shear: the coarse fraction at the end wall falls from 0.994 to 0.841 (measured); what
    holds for any closure (the bounded scheme, docs/numerics.md) holds here: the deposit
    averaged along x is the feed (a conservation law; measured 3.9e-16), the classes sum to
    1 within [0, 1] (to the Newton tolerance: measured 2.5e-14, the paper's closures 2.0e-13
    on this grid), the per-class mass balance (measured 9.4e-16)."""
    r = dem_closures
    paper = heap.solve_steady(A, THIRDS, **FIG1, nx=50, nz=10)
    assert paper.deposit[2, -1] - r.deposit[2, -1] > 0.1
    np.testing.assert_allclose(r.deposit_average(), 1 / 3, rtol=0, atol=4e-15)
    np.testing.assert_allclose(r.phi.sum(axis=0), 1.0, rtol=0, atol=2e-13)
    assert r.phi.min() >= 0 and r.phi.max() <= 1 and r.diagnostics["bounded"]
    assert max(map(abs, r.diagnostics["mass_balance"])) < 9e-15
    assert r.parameters["D"] is None and "ShearDiffusion" in r.parameters["diffusion"]


def test_a_varying_b_conserves_every_class_in_a_transient():
    """The DEM's B(I) through a feed switch and a rate that changes at 1 s (two sets of face
    closures): bed + change of inventory = fed per class, a conservation law to the stages'
    Newton tolerance (by default 1e-8 scaled per cell, from rtol and atol: measured 1.5e-10,
    9.8e-12 before the stages started from predictions, which take fewer Newton steps and
    so end nearer the tolerance; 3.5e-13 with the stages solved to 1e-10),
    the classes sum to 1 in [0, 1] (measured 6.0e-14, 6.2e-15 before the predictions; each
    stage's Newton solve holds the sum to 1e-10, SUM_TOLERANCE)."""
    with pytest.warns(ClosureWarning, match="evaluated at its composition at t = 0"):
        r = heap.solve_transient(A, lambda t: [0.6, 0.3, 0.1] if t < 0.5 else [0.1, 0.3, 0.6],
                                 **FLOW, diffusion=ShearDiffusion(), segregation=DEM_B, nx=24,
                                 nz=6, t_end=1.5, breakpoints=(0.5, 1.0),
                                 rate=lambda t: 1.0 if t < 1.0 else 0.4, progress=False)
    assert max(map(abs, r.diagnostics["conservation_error"])) < 1e-9
    np.testing.assert_allclose(r.phi.sum(axis=0), 1.0, rtol=0, atol=5e-13)
    assert r.phi.min() >= 0 and r.phi.max() <= 1


def test_shear_diffusion_on_the_faces_follows_the_kinematics_and_the_rate():
    """D_f = C gammadot_f dbar_feed^2 with the kinematics' closed-form shear rate at the face
    (heap_shear_rate) and the feed's mean diameter 2.4 mm (measured 2.2e-16 relative), and
    half of it at half the feed rate (measured 0)."""
    p = heap.HeapProblem(A, [0.2, 0.3, 0.5], **FLOW, diffusion=ShearDiffusion(), nx=20,
                         nz=6, rate=lambda t: 1.0 if t < 1.0 else 0.5)
    g = p.geometry
    gd = heap_shear_rate(g.x[:, None], g.z_edges[None, 1:-1], FIG1["q"], FIG1["L"],
                         FIG1["delta"])
    dbar = 0.2e-3 + 0.6e-3 + 1.5e-3
    np.testing.assert_allclose(p.face_closures(0.0).diffusivity, 0.042 * gd * dbar**2,
                               rtol=1e-15)
    np.testing.assert_allclose(p.face_closures(1.0).diffusivity,
                               0.5 * p.face_closures(0.0).diffusivity, rtol=1e-15)
    assert p.face_closures(0.0).factor is None


@pytest.mark.parametrize("diffusion, change", [(ShearDiffusion(), (0.0, 1e-14)),
                                               (1.4e-6, (0.3, 1.0))],
                         ids=["shear", "constant"])
def test_a_standing_layer_stays_put_only_where_d_follows_the_shear(diffusion, change):
    """The feed stops at 2 s (rate 0: the layer stands still) and the run goes on to 10 s.
    With D = C gammadot dbar^2, D = 0 with the shear and nothing moves: the field at 10 s is
    the field at 2 s (measured 0 apart: every flux vanishes, so each stage returns its old
    value); with a constant D it remixes (measured 0.63 in the largest cell). Either way the
    layer changed before the stop (measured 0.24 and 0.34 between 1 and 2 s)."""
    r = heap.solve_transient(A, THIRDS, **FLOW, diffusion=diffusion, nx=24, nz=6,
                             rate=lambda t: 1.0 if t < 2.0 else 0.0, t_end=10.0,
                             breakpoints=(2.0,), output_every=1.0, record=True,
                             progress=False)
    np.testing.assert_allclose(r.history_axis, np.arange(11.0), rtol=0, atol=1e-12)
    moved = np.abs(r.history[-1] - r.history[2]).max()
    assert change[0] <= moved <= change[1], moved
    assert np.abs(r.history[2] - r.history[1]).max() > 0.1


def _steps(t):
    return 1.0 if t < 0.1 else 0.5 if t < 0.2 else 0.0


def test_the_range_warning_is_given_once_per_solve():
    """The DEM table's I range (0.26..0.66) holds on few faces of the figure-1 heap (I from
    0 to 0.81): one PercolationWarning per solve, counting the faces, for a steady solve and
    for a transient that meets three feed rates (not one per face, rate or step)."""
    for solve in (lambda: heap.solve_steady(A, THIRDS, **FIG1, nx=20, nz=6, segregation=DEM_B),
                  lambda: heap.solve_transient(A, THIRDS, **FIG1, nx=20, nz=6,
                                               segregation=DEM_B, t_end=0.3, rate=_steps,
                                               breakpoints=(0.1, 0.2), progress=False)):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            solve()
        messages = [str(w.message) for w in caught if issubclass(w.category,
                                                                  PercolationWarning)]
        assert len(messages) == 1 and re.match(r"TabulatedB: \d+ of \d+ flowing points",
                                                messages[0]), messages


def test_the_closures_example_of_the_model_page_prints_what_it_says(tmp_path, monkeypatch):
    """docs/model.md's example runs as written and prints its stated numbers (the checker of
    the README's snippets: each number to half a unit of its last digit)."""
    from test_doc_snippets import _instrument, check

    page = Path(__file__).resolve().parents[1] / "docs" / "model.md"
    (code,) = re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S)
    assert code.count("# ->") == 4
    monkeypatch.chdir(tmp_path)
    exec(compile(_instrument(code), "<model.md>", "exec"),
         {"__name__": "__snippet__", "__check": check})


class _Pointwise:
    """A segregation closure with S point by point only (no ``factored`` form)."""

    def s_matrix(self, state, diameters, c=None, *, warn=True):
        return ConstantB().s_matrix(state, diameters)

    def check(self, state, diameters):
        pass


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(diffusion=ShearDiffusion()), ValueError, "give D= .* or diffusion= .*not both"),
    (dict(D=None), TypeError, "D must be a number .*or give diffusion="),
    (dict(segregation=DEM_B, B=0.2), ValueError, "give segregation= .* not both"),
    (dict(segregation=DEM_B, law=LogRatioLaw(0.2)), ValueError, "not both"),
    (dict(segregation=JingInertial(kinematic=0.0)), ValueError, "JingInertial cannot be "
     "written as a size-only law times a factor"),
    (dict(segregation=object()), TypeError, "segregation must be a closure"),
    (dict(segregation=_Pointwise()), TypeError, "segregation _Pointwise has no factored"),
    (dict(law="eq. 2.3"), TypeError, "law must be a callable"),
    (dict(diffusion="fast", D=None), TypeError, "diffusion must be a closure or a number"),
    (dict(density=0.0), ValueError, "density must be a finite number > 0"),
    (dict(solid_fraction=1.5), ValueError, "solid_fraction"),
    (dict(angle=90.0), ValueError, "angle"),
])
def test_bad_closures(kwargs, error, match):
    with pytest.raises(error, match=match):
        heap.HeapProblem(A, THIRDS, **{**FIG1, **kwargs}, nx=8, nz=4)


# -- the closures in a result -------------------------------------------------------------

def test_exported_percolation_velocities_carry_the_closure_factor(tmp_path):
    """w_p = gammadot b sum_j s_ij c_j per cell. A uniform B(I) = 0.26 exports the w_p of
    ConstantB(0.26) (on ConstantB's field: measured 3.5e-16 of max |w_p|; each on its own
    field, in the VTU: 5.5e-14); a varying B(I) = 0.4 - 0.3 I (0.15..0.40 here) against
    b(I), the shear rate and eq. 2.3 with B = 1 computed here from the closed-form
    kinematics and the lithostatic state of docs/model.md (measured 3.4e-16 of max |w_p|,
    b itself 1.4e-16; the shear rate without b is off by 4.4 max |w_p|)."""
    import meshio

    from fipy_seg.results.vtu import export_result

    kw = dict(nx=20, nz=6)
    paper = heap.solve_steady(A, THIRDS, **FIG1, **kw)
    flat = heap.solve_steady(A, THIRDS, **FIG1, **kw, segregation=FLAT_B)
    scale = np.abs(paper.percolation_velocity()).max()
    np.testing.assert_allclose(flat.percolation_velocity(paper.phi),
                               paper.percolation_velocity(), rtol=0, atol=4e-15 * scale)
    exported = [meshio.read(export_result(r, tmp_path / name)[0]).cell_data
                for r, name in ((paper, "paper"), (flat, "flat"))]
    for c in ("1mm", "2mm", "3mm"):
        np.testing.assert_allclose(exported[1][f"w_p_{c}_m_s"][0],
                                   exported[0][f"w_p_{c}_m_s"][0], rtol=0, atol=5e-13 * scale)

    rho, phi_s, angle = 2600.0, 0.58, 30.0
    r = heap.solve_steady(A, THIRDS, **FIG1, **kw, density=rho, solid_fraction=phi_s,
                          angle=angle, segregation=TabulatedB([0.0, 1.0], [0.4, 0.1],
                                                              interpolation="linear"))
    X, Z = np.meshgrid(r.x, r.z)                                     # (nz, nx): grid order
    gd = heap_shear_rate(X, Z, FIG1["q"], FIG1["L"], FIG1["delta"]).ravel()
    dbar = float(A @ THIRDS)
    weight = phi_s * rho * 9.81 * np.cos(np.radians(angle))           # dp/d(-z) [Pa/m]
    p = np.maximum(weight * -Z.ravel(), weight * dbar / 2)
    inertial = gd * dbar / np.sqrt(p / rho)
    assert 0.05 < inertial.max() < 1.0                               # inside the table
    b = 0.4 - 0.3 * inertial
    s = np.minimum(A[:, None], A[None, :]) * np.log(A[:, None] / A[None, :])
    expected = b * gd * (s @ r.phi.reshape(3, -1))
    np.testing.assert_allclose(r.percolation_velocity(), expected, rtol=0,
                               atol=3e-15 * np.abs(expected).max())
    np.testing.assert_allclose(r.segregation_factor, b, rtol=1e-15)
