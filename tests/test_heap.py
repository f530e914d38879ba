"""Bounded heap: kinematics, boundaries, the steady solver and the FiPy transient solver."""

import numpy as np
import pytest

from conftest import observed_order
from fipy_seg import heap
from fipy_seg.kinematics import heap_feed_rate, heap_velocity

FIG1 = dict(L=0.467, delta=0.01, q=5.2e-4, D=1.4e-6)
A = np.array([1e-3, 2e-3, 3e-3])


def test_feed_rate_of_figure_1():
    assert heap_feed_rate(11.7e-3, 15e-3) == pytest.approx(5.2e-4, rel=1e-12)


def test_face_velocity_is_discretely_divergence_free_and_matches_the_kinematics():
    g = heap.HeapGeometry(FIG1["L"], FIG1["delta"], FIG1["q"], 2.3, 30, 12)
    vel = g.face_velocity()
    mesh = g.mesh
    normal_flux = (vel * np.asarray(mesh.faceNormals)).sum(axis=0) * np.asarray(mesh._faceAreas)
    # net outflow of every cell: interior cells zero; inlet and base cells balance the
    # boundary terms exactly.
    net = np.zeros(mesh.numberOfCells)
    cells = np.asarray(mesh.faceCellIDs.filled(-1))
    np.add.at(net, cells[0], normal_flux)
    interior = cells[1] >= 0
    np.add.at(net, cells[1, interior], -normal_flux[interior])
    # exterior faces carry no convective flux in FiPy; remove them and add the boundary terms
    ext = ~interior
    np.add.at(net, cells[0, ext], -normal_flux[ext])
    volume = g.dx * g.dz
    net += volume * (g.sink() - g.source(np.ones(1))[0])
    np.testing.assert_allclose(net, 0.0, atol=1e-14 * FIG1["q"])
    assert g.inflow().sum() * volume == pytest.approx(FIG1["q"], rel=1e-12)
    assert g.outflow().sum() * volume == pytest.approx(FIG1["q"], rel=1e-12)
    # face-averaged velocities approach the point kinematics at the face centres
    xf, zf = np.asarray(mesh.faceCenters)
    u, w = heap_velocity(xf, zf, FIG1["q"], FIG1["L"], FIG1["delta"])
    vertical = np.abs(np.asarray(mesh.faceNormals)[0]) > 0.5
    np.testing.assert_allclose(vel[0, vertical], u[vertical], rtol=2e-3)
    np.testing.assert_allclose(vel[1, ~vertical], w[~vertical], rtol=1e-12, atol=1e-15)


@pytest.fixture(scope="module")
def short_run():
    return heap.solve_transient(A, [0.2, 0.3, 0.5], **FIG1, t_end=0.3, nx=20, nz=6, record=True,
                                progress=False)


def test_per_step_mass_budget_is_exact(short_run):
    r = short_run
    g = heap.HeapGeometry(FIG1["L"], FIG1["delta"], FIG1["q"], 2.3, 20, 6)
    vol = g.dx * g.dz
    mass = r.history.sum(axis=(2, 3)) * vol                       # (steps, n)
    dt = np.diff(r.history_axis)
    out = (r.history[1:, :, 0, :] * g.outflow() * vol).sum(axis=2)
    inflow = FIG1["q"] * np.array([0.2, 0.3, 0.5])
    budget = (mass[1:] - mass[:-1]) / dt[:, None] - (inflow - out)
    np.testing.assert_allclose(budget, 0.0, atol=1e-9 * FIG1["q"])


def test_mixture_invariants(short_run):
    h = short_run.history
    np.testing.assert_allclose(h.sum(axis=1), 1.0, atol=1e-9)
    assert h.min() >= 0 and h.max() <= 1
    # segregation has started: fines in the bottom row near the inlet, coarse on top
    assert short_run.phi[0, 0, 2] > 0.2 and short_run.phi[2, -1, 2] > 0.5


def test_no_percolation_keeps_the_feed_everywhere():
    r = heap.solve_transient(A, [0.2, 0.3, 0.5], **FIG1, t_end=0.2, nx=12, nz=4, B=0.0,
                             progress=False)
    np.testing.assert_allclose(r.phi, np.array([0.2, 0.3, 0.5])[:, None, None] * np.ones((4, 12)),
                               atol=1e-12)


def test_time_varying_feed_enters_through_the_inlet():
    feed = lambda t: [0.2, 0.3, 0.5] if t < 0.05 else [0.6, 0.2, 0.2]  # noqa: E731
    r = heap.solve_transient(A, feed, **FIG1, t_end=1.0, nx=12, nz=4, B=0.0, progress=False)
    # the fast surface cell at the inlet has mostly taken up the new feed, the slow base less
    assert r.phi[0, -1, 0] > 0.5 and r.phi[0, 0, 0] < r.phi[0, -1, 0]
    np.testing.assert_allclose(r.phi.sum(axis=0), 1.0, atol=1e-10)


@pytest.mark.parametrize("kwargs, match", [
    (dict(L=0.0), "L must be finite and > 0"), (dict(delta=-1.0), "delta must be"),
    (dict(q=np.nan), "q must be"), (dict(D=0.0), "D must be finite and > 0"),
    (dict(k=0.0), "k must be"), (dict(nx=2), "nx must be an integer"),
    (dict(feed_fractions=[0.5, 0.6, 0.1]), "feed_fractions must sum to 1"),
    (dict(feed_fractions=[0.5, 0.5]), "one entry per class"),
])
@pytest.mark.parametrize("solver", ["steady", "transient"])
def test_bad_input(kwargs, match, solver):
    args = dict(diameters=A, feed_fractions=[1 / 3] * 3, **FIG1)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        if solver == "steady":
            heap.solve_steady(**args)
        else:
            heap.solve_transient(**args, t_end=1.0)


@pytest.fixture(scope="module")
def default_steady():
    return heap.solve_steady(A, [1 / 3] * 3, **FIG1)


def test_steady_outputs_and_invariants(default_steady):
    r = default_steady
    assert r.x_over_L.shape == (200,) and r.deposit.shape == (3, 200)
    assert r.phi.shape == (3, 40, 200)
    # at steady state the deposit averaged along x is the feed (uniform base outflow q/L)
    np.testing.assert_allclose(r.deposit.mean(axis=1), 1 / 3, atol=1e-6)
    assert max(abs(m) for m in r.diagnostics["mass_balance"]) < 1e-12
    np.testing.assert_allclose(r.phi.sum(axis=0), 1.0, atol=1e-12)
    assert r.phi.min() >= 0 and r.phi.max() <= 1
    assert r.diagnostics["limited_columns"] == 0


def _centroids(r):
    return (r.deposit * r.x_over_L).sum(axis=1) / r.deposit.sum(axis=1)


def test_small_upstream_large_downstream_and_sharper_with_less_diffusion(default_steady):
    xc = _centroids(default_steady)
    assert xc[0] < xc[1] < xc[2]
    spreads = []
    for d in (2.8e-6, 1.4e-6, 0.7e-6):
        r = heap.solve_steady(A, [1 / 3] * 3, **{**FIG1, "D": d}, nx=100, nz=20)
        c = _centroids(r)
        spreads.append(c[2] - c[0])
    assert spreads[0] < spreads[1] < spreads[2]


def test_no_percolation_steady_is_the_feed():
    r = heap.solve_steady(A, [0.2, 0.3, 0.5], **FIG1, B=0.0, nx=50, nz=10)
    np.testing.assert_allclose(r.phi, np.array([0.2, 0.3, 0.5])[:, None, None] * np.ones((10, 50)),
                               atol=1e-13)


def test_grid_convergence_and_default_error_estimate():
    """Deposit profiles on 3 grids against a 4x finer reference; observed order, and the error
    at the default 200 x 40 from Richardson extrapolation, below the issue's 0.01."""
    xs = np.linspace(0.02, 0.98, 97)

    def deposit(nx, nz):
        r = heap.solve_steady(A, [1 / 3] * 3, **FIG1, nx=nx, nz=nz)
        return np.array([np.interp(xs, r.x_over_L, d) for d in r.deposit])

    grids = [(50, 10), (100, 20), (200, 40), (400, 80)]
    sols = [deposit(*g) for g in grids]
    ref = deposit(800, 160)
    errors = [np.abs(d - ref).max() for d in sols]
    order = observed_order([g[0] for g in grids], errors)
    assert order > 1.4, (errors, order)
    p = np.log2(errors[1] / errors[2])                    # local order between 100 and 200
    richardson = np.abs(sols[2] - sols[3]).max() / (1 - 2.0 ** -p)
    assert richardson < 0.01
    assert errors[2] < 0.01


def test_first_order_along_the_flow_is_worse():
    fine = heap.solve_steady(A, [1 / 3] * 3, **FIG1, nx=800, nz=40)
    xs = np.linspace(0.02, 0.98, 97)

    def err(r):
        return max(np.abs(np.interp(xs, r.x_over_L, d) - np.interp(xs, fine.x_over_L, f)).max()
                   for d, f in zip(r.deposit, fine.deposit))

    second = heap.solve_steady(A, [1 / 3] * 3, **FIG1, nx=200, nz=40)
    first = heap.solve_steady(A, [1 / 3] * 3, **FIG1, nx=200, nz=40, second_order=False)
    assert err(first) > 3 * err(second)


@pytest.mark.slow
def test_transient_reaches_the_direct_steady_solution():
    f = [0.2, 0.3, 0.5]
    grid = dict(nx=40, nz=8)               # fine enough that no column needs limiting
    steady = heap.solve_steady(A, f, **FIG1, **grid)
    assert steady.diagnostics["limited_columns"] == 0
    tr = heap.solve_transient(A, f, **FIG1, **grid, t_end=None, steady_tol=1e-7, dt_max=5.0,
                              progress=False)
    assert tr.diagnostics["steady"]
    np.testing.assert_allclose(tr.phi, steady.phi, atol=2e-6)
    np.testing.assert_allclose(tr.deposit.mean(axis=1), f, atol=1e-6)
