"""Conical heap: cylindrical kinematics, boundary budget, planar limit, convergence, the
revolved pile, bounds, the transient's steady state, and the closures on the cone (against
the release before them, ConstantB and the scheme's conservation laws)."""

import numpy as np
import pytest
from conftest import observed_order

from fipy_seg import cone, heap
from fipy_seg.apps import accuracy
from fipy_seg.base.paper import CONE
from fipy_seg.physics.closures import ShearDiffusion, TabulatedB
from fipy_seg.results.vtu import export_result

A = np.array([1e-3, 2e-3, 3e-3])
GEOM = CONE


def test_flow_is_discretely_divergence_free_in_cylindrical_form():
    """Per radian: every cell's fluxes balance, what enters through the inlet is the feed not
    deposited inside the feed zone, Q (1 - r_feed^2/R^2), and it all leaves at the base
    (closed forms, exact for fluxes from the stream function: divergence measured 0,
    inflow, outflow and deposition rate 2e-16 relative)."""
    g = cone.ConeGeometry(GEOM["R"], GEOM["r_feed"], GEOM["delta"], GEOM["Q"], 2.3, 24, 8)
    f = g.fluxes()
    assert f.divergence() < 1e-13
    per_radian = GEOM["Q"] / (2 * np.pi) * (1 - (GEOM["r_feed"] / GEOM["R"]) ** 2)
    assert f.qx[0].sum() == pytest.approx(per_radian, rel=1e-14, abs=0)
    assert -f.qz[:, 0].sum() == pytest.approx(per_radian, rel=1e-14, abs=0)
    assert g.deposition_rate() == pytest.approx(GEOM["Q"] / (np.pi * GEOM["R"] ** 2), rel=1e-14,
                                                abs=0)


@pytest.mark.fipy
def test_fipy_mesh_carries_the_same_flow():
    """The FiPy engine's cylindrical mesh: face velocities times FiPy's face areas balance the
    inlet source and the base sink in every cell (a conservation law: round-off, measured
    8.8e-17 of the largest face flux)."""
    from fipy_seg.backends.fipy.compat import face_areas
    from fipy_seg.backends.fipy.engine import LayerMesh

    g = cone.ConeGeometry(GEOM["R"], GEOM["r_feed"], GEOM["delta"], GEOM["Q"], 2.3, 24, 8)
    lm = LayerMesh(g.edges, g.z_edges, cylindrical=True)
    f = g.fluxes()
    mesh = lm.mesh
    flux = (lm.velocity(f) * np.asarray(mesh.faceNormals)).sum(axis=0) * face_areas(mesh)
    cells = np.asarray(mesh.faceCellIDs.filled(-1))
    interior = cells[1] >= 0
    net = np.zeros(mesh.numberOfCells)
    np.add.at(net, cells[0, interior], flux[interior])
    np.add.at(net, cells[1, interior], -flux[interior])
    net += lm.volume * (lm.sink(f) - lm.source(f, np.ones(1))[0])
    np.testing.assert_allclose(net, 0.0, atol=1e-15 * np.abs(flux).max())


@pytest.fixture(scope="module")
def steady():
    return cone.solve_steady(A, [0.2, 0.3, 0.5], **GEOM)


def test_deposit_over_the_base_area_is_the_feed(steady):
    """A conservation law at steady state, exact for the scheme to the Newton tolerance
    (1e-11 per column): measured 3.4e-12; the classes sum to 1 to 4.7e-12."""
    np.testing.assert_allclose(steady.deposit_average(), [0.2, 0.3, 0.5], rtol=0, atol=3e-11)
    np.testing.assert_allclose(steady.phi.sum(axis=0), 1.0, rtol=0, atol=3e-11)
    assert steady.phi.min() >= 0 and steady.phi.max() <= 1
    columns = steady.grid.shape[1]
    assert steady.r_over_R.shape == (columns,) and steady.deposit.shape == (3, columns)
    c = (steady.deposit * steady.r).sum(axis=1) / steady.deposit.sum(axis=1)
    assert c[0] < c[1] < c[2]                           # fines near the feed, coarse at the wall


def test_no_percolation_gives_the_feed():
    """Closed form: the feed everywhere (measured 0)."""
    r = cone.solve_steady(A, [0.2, 0.3, 0.5], **GEOM, B=0.0, nr=30, nz=6)
    np.testing.assert_allclose(r.phi, np.array([0.2, 0.3, 0.5])[:, None, None] * np.ones((6, 30)),
                               rtol=0, atol=1e-14)


def test_reduces_to_the_planar_heap_when_curvature_vanishes():
    """R and r large with the radial extent L fixed and the same flow near the wall
    (Q = q pi R^2 / L): the deviation from the planar heap (an independent geometry's
    solver) falls like L/R: measured 0.035 at R = 5 m, 0.0034 at 50 m (ratio 10.3)."""
    L, q = 0.467, 5.2e-4
    planar = heap.solve_steady(A, [1 / 3] * 3, L=L, delta=0.01, q=q, D=1.4e-6, nx=100, nz=20)
    dev = []
    for R in (5.0, 50.0):
        c = cone.solve_steady(A, [1 / 3] * 3, R=R, r_feed=R - L, delta=0.01,
                              Q=q * np.pi * R**2 / L, D=1.4e-6, nr=100, nz=20)
        dev.append(np.abs(c.deposit - planar.deposit).max())
    assert dev[1] < 0.005
    assert 7 < dev[0] / dev[1] < 13                     # first order in L/R


def test_uniform_grids_converge_and_the_feed_zone_needs_grading():
    """Uniform grids against a 4x finer uniform grid of the same scheme: second order away
    from the feed zone; within 0.2 R of it the inlet corner, where the sublayers are
    l = D / (max|S| gammadot) = 18 um thin (the flow per unit circumference is largest
    there), converges slowly and the uniform 200 x 40 grid is wrong by 0.056 (measured;
    0.18, 0.12 on the coarser grids). Away from it: 0.107, 0.030, 0.0078, order 1.89."""
    rs = np.linspace(0.08, 0.98, 91)

    def deposit(nr, nz):
        r = cone.solve_steady(A, [1 / 3] * 3, **GEOM, nr=nr, nz=nz, grading="uniform")
        return np.array([np.interp(rs, r.r_over_R, d) for d in r.deposit])

    grids = [(50, 10), (100, 20), (200, 40)]
    ref = deposit(800, 160)
    err = [np.abs(deposit(*g) - ref).max(axis=0) for g in grids]
    outer = [e[rs >= 0.2].max() for e in err]
    assert observed_order([g[0] for g in grids], outer) > 1.8, outer
    inner = [e[rs < 0.2].max() for e in err]
    assert inner[0] > inner[1] > inner[2] > 0.03, inner


def test_default_grid_meets_the_accuracy_target():
    """The default grid, graded at the feed, the base and the surface, against its cells
    split 2x and 4x (fipy_seg.apps.accuracy; same scheme refined): deposit error below 0.01
    near the feed and away (measured 6.2e-3, 5.6e-3), second order away (1.99)."""
    s = accuracy.study("cone-3")
    assert s.error_near < 0.01 and s.error_away < 0.01, s
    assert s.error_near > 1e-3 and s.error_away > 1e-3, s
    assert s.order_away > 1.7 and 0.5 < s.order_near < 1.5, s


def test_export_and_revolved_pile(tmp_path, steady):
    """The revolved views: the layer's volume is 2 pi int r dA to round-off of the polygon
    (exact by construction; measured 5e-15 relative), the bed and the layer keep their
    volume averages (round-off: 3.3e-16), the pile is conical (its top falls from the feed
    zone to the wall)."""
    import pyvista as pv

    from fipy_seg.results.vtu import export_layer_views

    vtu = export_result(steady, tmp_path / "cone")[0]
    grid = pv.read(vtu)
    np.testing.assert_array_equal(grid.cell_data["c_1mm"], steady.phi[0].ravel())
    files = {f.name: f for f in export_layer_views(steady, tmp_path / "cone", segments=16,
                                                    turn=2 * np.pi)}
    layer = pv.read(files["cone_layer3d.vtu"])
    vol = layer.compute_cell_sizes(length=False, area=False).cell_data["Volume"]
    exact = np.pi * (GEOM["R"] ** 2 - GEOM["r_feed"] ** 2) * GEOM["delta"]
    assert vol.min() > 0 and vol.sum() == pytest.approx(exact, rel=5e-14, abs=0)
    # on the views' coarser grid (export.VIEW_CELLS) the merged cells carry volume averages:
    # the bed's volume-weighted composition is still the deposit averaged over the base
    bed = pv.read(files["cone_bed3d.vtu"])
    assert bed.n_cells == 16 * steady.steady_bed().phi.shape[1] * min(100, steady.grid.shape[1])
    bvol = bed.compute_cell_sizes(length=False, area=False).cell_data["Volume"]
    np.testing.assert_allclose((bed.cell_data["c_3mm"] * bvol).sum() / bvol.sum(),
                               steady.deposit_average()[2], rtol=1e-14)
    np.testing.assert_allclose((layer.cell_data["c_3mm"] * vol).sum() / vol.sum(),
                               (steady.phi[2] * steady.grid.volumes.reshape(
                                   steady.phi.shape[1:])).sum() / steady.grid.volumes.sum(),
                               rtol=1e-14)
    centres = bed.cell_centers().points
    radius = np.hypot(centres[:, 0], centres[:, 1])
    inner, outer = centres[radius < 0.1, 2].max(), centres[radius > 0.45, 2].max()
    assert inner - outer > 0.3 * np.tan(np.radians(27.0))


def test_saved_cone_reloads_as_a_cone(tmp_path, steady):
    from fipy_seg.results.storage import load_result, save_result

    back = load_result(save_result(steady, tmp_path / "cone"))
    assert type(back) is cone.ConeResult
    np.testing.assert_array_equal(back.deposit, steady.deposit)
    np.testing.assert_array_equal(back.deposit_average(), steady.deposit_average())
    # the reloaded result exports on its own axisymmetric mesh, not a planar one
    import pyvista as pv

    grid = pv.read(export_result(back, tmp_path / "again")[0])
    assert grid.bounds[0] == pytest.approx(GEOM["r_feed"], rel=1e-14, abs=0)   # measured 0
    assert back.R == GEOM["R"] and not hasattr(back, "L")


@pytest.mark.parametrize("kwargs, match", [
    (dict(r_feed=0.6), "r_feed must be smaller than R"), (dict(Q=0.0), "Q must be"),
    (dict(R=-1.0), "R must be"), (dict(nr=1), "nr must be an integer"),
    (dict(feed_fractions=[0.5, 0.5, 0.5]), "feed_fractions must sum to 1"),
])
def test_bad_input(kwargs, match):
    args = dict(diameters=A, feed_fractions=[1 / 3] * 3, **GEOM)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        cone.solve_steady(**args)


@pytest.mark.parametrize("D, over", [(1e-7, 1e-12), (1e-9, 1e-11)])
def test_bounded_on_a_coarse_grid_at_low_diffusivity(D, over):
    """40 x 8 with the feed zone at 0.03 m (the earlier scheme undershot by 3e-5 there). No
    undershoot; the overshoot is the Newton tolerance (1e-11 relative per cell): measured
    7.0e-14 at D = 1e-7, 1.4e-12 at 1e-9; the deposit over the base area is the feed (a
    conservation law) to 1.6e-11 and 1.5e-11."""
    r = cone.solve_steady(A, [0.2, 0.3, 0.5], **{**GEOM, "D": D}, nr=40, nz=8)
    assert r.phi.min() >= 0 and r.phi.max() <= 1 + over and r.diagnostics["bounded"]
    np.testing.assert_allclose(r.deposit_average(), [0.2, 0.3, 0.5], rtol=0, atol=1e-10)


def test_transient_reaches_the_direct_steady_solution_with_repaired_columns():
    """The steady state of the transient is the direct solver's, including columns whose
    outflow faces the scheme repaired to stay positive (the same discrete equations, not
    independent, the stages solved to 1e-10: measured 8.3e-10 apart, steady residual 1e-9
    1/s)."""
    f = [0.2, 0.3, 0.5]
    grid = dict(nr=40, nz=8)
    st = cone.solve_steady(A, f, **GEOM, **grid)
    assert st.diagnostics["repaired_columns"] > 0
    tr = cone.solve_transient(A, f, **GEOM, **grid, t_end=None, steady_tol=1e-9, tol=1e-10,
                              progress=False)
    assert tr.diagnostics["steady"]
    np.testing.assert_allclose(tr.phi, st.phi, rtol=0, atol=5e-9)
    assert tr.phi.min() >= 0


# -- closures ------------------------------------------------------------------------------

FLOW = {k: v for k, v in GEOM.items() if k != "D"}
DEM_B = TabulatedB([0.26, 0.41, 0.66], [0.091, 0.063, 0.039])    # docs/dem.md
FEED = [0.2, 0.3, 0.5]


def test_the_paper_closures_give_the_numbers_of_the_release_before_them():
    """The README's cone on 24 x 6 cells (graded: 57 x 45) against the release before the
    closures (recorded to 17 digits; measured 0 apart until the pair flux's face values were
    compiled, 2.2e-12 since: the same sums in another order); a uniform B(I) = 0.26 (a
    factor on each face's shear rate instead of S's prefactor) is ConstantB to the round-off
    this graded grid amplifies: measured 6.9e-12, where B one ulp above 0.26 moves the field
    by 6.7e-12 (the reference for both tolerances)."""
    before = [[0.20677629335584624, 0.39130271991147775, 4.7286209992824875e-07],
              [0.3034774088196221, 0.3501533057739119, 0.0014466152388418914],
              [0.4897462978288238, 0.25854397431455856, 0.9985529118990578]]
    r = cone.solve_steady(A, FEED, **GEOM, nr=24, nz=6)
    np.testing.assert_allclose(r.phi[:, 0, [0, 20, -1]], before, rtol=0, atol=1e-11)
    flat = cone.solve_steady(A, FEED, **GEOM, nr=24, nz=6,
                             segregation=TabulatedB([1e-4, 100.0], [0.26, 0.26]))
    np.testing.assert_allclose(flat.phi, r.phi, rtol=0, atol=2e-11)


def test_state_dependent_closures_keep_the_cone_conservative_and_bounded():
    """D = C gammadot dbar^2 and the DEM's B(I) on the cone (I up to 7 by the feed zone):
    the coarse fraction at the wall falls from 0.999 to 0.81 (measured); the deposit over
    the base area is the feed (a conservation law, measured 4.4e-16), the classes sum to 1
    (measured 1.6e-13, the Newton tolerance) within [0, 1]."""
    r = cone.solve_steady(A, FEED, **FLOW, nr=24, nz=6, diffusion=ShearDiffusion(),
                          segregation=DEM_B)
    assert r.deposit[2, -1] < 0.9
    np.testing.assert_allclose(r.deposit_average(), FEED, rtol=0, atol=4e-15)
    np.testing.assert_allclose(r.phi.sum(axis=0), 1.0, rtol=0, atol=1e-12)
    assert r.phi.min() >= 0 and r.phi.max() <= 1


def test_a_standing_cone_stays_put_when_d_follows_the_shear():
    """The feed stops at 0.5 s: the field at 1 s is the field at 0.5 s (measured 0 apart;
    it moved by 0.039 between 0.25 and 0.5 s), and each class's bed plus inventory change is
    what was fed, to the stages' Newton tolerance (by default 1e-8, from rtol and atol:
    measured 1.7e-11, 9.9e-12 before the stages started from predictions; 3.5e-13 with the
    stages solved to 1e-10)."""
    r = cone.solve_transient(A, FEED, **FLOW, nr=24, nz=6, diffusion=ShearDiffusion(),
                             segregation=DEM_B, t_end=1.0, rate=lambda t: 1.0 if t < 0.5 else 0.0,
                             breakpoints=(0.5,), output_every=0.25, record=True,
                             progress=False)
    assert np.abs(r.history[-1] - r.history[2]).max() <= 1e-14
    assert np.abs(r.history[2] - r.history[1]).max() > 0.01
    assert max(map(abs, r.diagnostics["conservation_error"])) < 1e-10



@pytest.mark.slow
def test_a_fifty_class_cone_answers_its_first_second():
    """Issue 19's list of runs over 120 s: the 50-bin log-normal cone (1-4 mm, d50 = 2 mm,
    sigma = 0.3) on its default grid to t = 1 s. It answers (51 steps, 40-48 s here: the
    bench's "cone target" row times it against 120 s), each class conserved to the stages'
    tolerance (bed + inventory change = fed, relative to what the class was fed: measured
    1.4e-7 at most, in the largest bin, 1.5e-3 of the feed; the stage tolerance is relative
    to the terms of all classes) and the classes summing to 1 (5.4e-12) within [0, 1]."""
    from fipy_seg.physics.percolation import PercolationWarning
    from fipy_seg.physics.sizes import bin_distribution, distribution

    classes = bin_distribution(distribution("lognormal", sigma=0.3, median=2e-3), 50, 1e-3,
                               4e-3)
    with pytest.warns(PercolationWarning):       # bins beyond the law's fit range, as asked
        r = cone.solve_transient(classes.diameters, classes.fractions, **CONE, nr=200, nz=40,
                                 t_end=1.0, progress=False)
    assert r.diagnostics["steps"] == 51 and r.diagnostics["rejected_steps"] == 0
    assert max(map(abs, r.diagnostics["conservation_error"])) < 1e-6
    np.testing.assert_allclose(r.phi.sum(axis=0), 1.0, rtol=0, atol=5e-11)
    assert r.phi.min() >= 0 and r.phi.max() <= 1
