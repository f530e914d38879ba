"""Bounded heap: kinematics, boundary budget and invariants of the FiPy transient solver."""

import numpy as np
import pytest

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
def test_bad_input(kwargs, match):
    args = dict(diameters=A, feed_fractions=[1 / 3] * 3, **FIG1, t_end=1.0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        heap.solve_transient(**args)
