"""Verification of the steady chute solver (paper eq. 3.6 with eq. 3.9 or 3.7)."""

import numpy as np
import pytest
from conftest import observed_order
from scipy.integrate import solve_bvp

from fipy_seg import bin_distribution, distribution, s_matrix
from fipy_seg.base import paper
from fipy_seg.geometries.chute import solve_steady
from fipy_seg.physics.kinematics import chute_profile
from fipy_seg.schemes.chute_cells import BorderedSteps, KrylovZeroFluxSystem

# docs/model.md (reference values): tridisperse a = 1, 2, 3, equal fractions, mass constraint,
# Gamma = 10; an independent reference (two other solvers agree to 5 digits).
TRIDISPERSE_TABLE = np.array([[zeta, *phi] for zeta, phi in paper.TRIDISPERSE_TABLE.items()])


def bidisperse_exact(zeta, m, P):
    """Small-particle fraction, mass constraint, no-flux, uniform shear (docs/model.md):
    a / (a + e^(P (zeta - m)) b), written as 1 / (1 + e^x) so that it does not overflow at
    large P."""
    a, b = -np.expm1(-m * P), -np.expm1(-(1 - m) * P)
    return np.exp(-np.logaddexp(0.0, P * (zeta - m) + np.log(b / a)))


@pytest.mark.parametrize("gamma, m", [(10.0, 0.5), (100.0, 0.3)])
def test_bidisperse_closed_form_second_order(gamma, m):
    """Against the closed form (independent): max error 2.2e-5 ... 3.4e-7 (Gamma 10) and
    2.4e-3 ... 3.8e-5 (Gamma 100) on 40 ... 320 cells, order 1.99 for both. The error at 320
    cells scales like (P h)^2: bound 3.2e-6 and 3.2e-4, 9.5x and 8.5x what is measured."""
    a = [1.0, 2.0]
    P = gamma * abs(s_matrix(a)[0, 1])
    cells = [40, 80, 160, 320]
    errors = []
    for n in cells:
        r = solve_steady(a, [m, 1 - m], Gamma=gamma, constraint="mass", cells=n)
        errors.append(np.abs(r.phi[0] - bidisperse_exact(r.z + 1, m, P)).max())
    order = observed_order(cells, errors)
    assert 1.8 < order < 2.2, (errors, order)
    assert errors[-1] < 1e-4 * (P / 10) ** 2, errors


def test_tridisperse_reference_table():
    """The 5-decimal table of docs/model.md (independent: two other solvers), so its rounding
    is 5e-6: measured 4.8e-6 inside (zeta = 0.5), 3.8e-6 at the walls (400 cells)."""
    r = solve_steady([1.0, 2.0, 3.0], [1 / 3] * 3, Gamma=10.0, constraint="mass", cells=400)
    # the table includes the walls: extrapolate from the cell centres with the same profile
    for zeta, *expected in TRIDISPERSE_TABLE:
        got = np.array([np.interp(zeta - 1, r.z, row, left=np.nan, right=np.nan) for row in r.phi])
        if zeta in (0.0, 1.0):
            edge = 0 if zeta == 0.0 else -1
            step = 1 if edge == 0 else -1
            got = 1.5 * r.phi[:, edge] - 0.5 * r.phi[:, edge + step]
        np.testing.assert_allclose(got, expected, rtol=0, atol=2e-5)


def test_invariants_and_outputs():
    """Exact invariants of the scheme (round-off: measured 2.2e-16 at most) and the ordering
    of the mean diameter."""
    c = bin_distribution(distribution("lognormal", sigma=0.3), 20, 0.5, 2.0)
    r = solve_steady(c, None, Gamma=175.0, constraint="mass")
    assert r.phi.shape == (20, 100) and r.z.shape == (100,)
    assert r.z[0] == pytest.approx(-1 + 0.005, rel=0, abs=1e-15)     # measured 0
    assert r.z[-1] == pytest.approx(-0.005, rel=0, abs=1e-15)         # measured 4.3e-18
    np.testing.assert_allclose(r.phi.sum(axis=0), 1.0, rtol=0, atol=1e-14)  # measured 2.2e-16
    assert r.phi.min() >= 0
    assert r.diagnostics["max_sum_error"] < 1e-14                     # measured 2.2e-16
    # eq. 3.9: measured 4.2e-17
    np.testing.assert_allclose(r.phi.mean(axis=1), c.fractions, rtol=0, atol=1e-14)
    # large grains on top: mean diameter increases towards the surface
    assert np.all(np.diff(r.mean_diameter) > 0)
    np.testing.assert_allclose(0.5 * (r.top_average + r.bottom_average), c.fractions, rtol=0,
                               atol=1e-14)                          # measured 5.6e-17
    assert r.top_average @ c.diameters > r.bottom_average @ c.diameters


@pytest.mark.parametrize("profile", ["linear", "bagnold"])
def test_flux_constraint(profile):
    a, f = [1.0, 1.5, 2.0], [0.2, 0.5, 0.3]
    r = solve_steady(a, f, Gamma=50.0, constraint="flux", cells=100, profile=profile)
    u = chute_profile(profile).velocity(r.z)
    # eq. 3.7, exact for the scheme: measured 2.2e-16
    np.testing.assert_allclose(r.phi @ u / u.sum(), f, rtol=0, atol=1e-14)
    mass = solve_steady(a, f, Gamma=50.0, constraint="mass", cells=100, profile=profile)
    # the flux constraint weights the fast surface: the bed below holds more fines
    assert r.phi[0, 0] > mass.phi[0, 0]


def test_no_segregation_without_percolation():
    """Closed form: the feed everywhere (measured 0)."""
    feed = np.array([[0.2], [0.3], [0.5]]) * np.ones(100)
    r = solve_steady([1.0, 2.0, 3.0], [0.2, 0.3, 0.5], Gamma=100.0, B=0.0)
    np.testing.assert_allclose(r.phi, feed, rtol=0, atol=1e-14)
    r = solve_steady([1.0, 2.0, 3.0], [0.2, 0.3, 0.5], Gamma=0.0)
    np.testing.assert_allclose(r.phi, feed, rtol=0, atol=1e-14)


def test_upwind_option_is_first_order():
    """Against the closed form: observed order 0.97 (errors 1.4e-2, 7.4e-3, 3.7e-3)."""
    a = [1.0, 2.0]
    P = 30 * abs(s_matrix(a)[0, 1])
    cells = [40, 80, 160]
    err = [np.abs(solve_steady(a, [0.5, 0.5], Gamma=30.0, cells=n, fitted=False).phi[0]
                  - bidisperse_exact(-1 + (np.arange(n) + 0.5) / n + 1, 0.5, P)).max()
           for n in cells]
    assert 0.8 < observed_order(cells, err) < 1.2


def _bvp_reference(classes, gamma, z):
    """Independent solution by collocation (scipy solve_bvp) of phi' = Gamma phi (S phi),
    M' = phi with M(-1) = 0, M(0) = f, to solve_bvp's tolerance 1e-7 (measured within
    1.2e-10 in L1 of its solution to 1e-9, which takes 5x longer at 50 classes)."""
    s = s_matrix(classes.diameters)
    n = classes.n
    f = classes.fractions

    def rhs(x, y):
        phi = y[:n]
        return np.vstack([gamma * phi * (s @ phi), phi])

    def jacobian(x, y):
        # d(Gamma phi_i (S phi)_i)/d phi_j = Gamma (delta_ij (S phi)_i + phi_i S_ij); M' = phi
        phi = y[:n]
        jac = np.zeros((2 * n, 2 * n, x.size))
        jac[:n, :n] = gamma * phi[:, None] * s[:, :, None]
        idx = np.arange(n)
        jac[idx, idx] += gamma * (s @ phi)
        jac[n + idx, idx] = 1.0
        return jac

    def bc(ya, yb):
        return np.concatenate([ya[n:], yb[n:] - f])

    def bc_jacobian(ya, yb):
        lower, upper = np.zeros((2, 2 * n, 2 * n))
        idx = np.arange(n)
        lower[idx, n + idx] = 1.0
        upper[n + idx, n + idx] = 1.0
        return lower, upper

    guess = solve_steady(classes, None, Gamma=gamma, constraint="mass", cells=800)
    mesh = np.concatenate([[-1.0], guess.z, [0.0]])
    phi0 = np.array([np.interp(mesh, guess.z, row) for row in guess.phi])
    m0 = np.concatenate([np.zeros((n, 1)), np.cumsum(phi0[:, 1:] * np.diff(mesh), axis=1)], axis=1)
    # the exact Jacobians: scipy's finite differences of 2n unknowns cost minutes at n = 50
    sol = solve_bvp(rhs, bc, mesh, np.vstack([phi0, m0]), fun_jac=jacobian,
                    bc_jac=bc_jacobian, tol=1e-7, max_nodes=200000)
    assert sol.success, sol.message
    return sol.sol(z)[:n]


@pytest.mark.slow
@pytest.mark.parametrize("n, gamma, tol", [(50, 200.0, 2e-3),     # measured 9.9e-4
                                           (10, 200.0, 2e-3),     # measured 8.1e-4
                                           (50, 10.0, 1e-5)])     # measured 1.2e-6
def test_default_resolution_accuracy_bar(n, gamma, tol):
    """The issue's bar: L1 distance between distributions < 0.01 at every depth, default
    cells, against scipy's solve_bvp (independent); ``tol`` is what each case reaches."""
    c = bin_distribution(distribution("lognormal", sigma=0.3), n, 0.5, 2.0)
    r = solve_steady(c, None, Gamma=gamma, constraint="mass")
    ref = _bvp_reference(c, gamma, r.z)
    l1 = np.abs(r.phi - ref).sum(axis=0).max()
    assert l1 < 0.01
    assert l1 < tol, l1


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(diameters=[1.0, -2.0]), ValueError, "diameters must be > 0"),
    (dict(diameters=[1.0, np.nan]), ValueError, "diameters must be finite"),
    (dict(diameters=[1.0]), ValueError, "at least 2 size classes"),
    (dict(diameters=[1.0, 1.0]), ValueError, "diameters must be distinct"),
    (dict(fractions=[0.5, -0.5]), ValueError, "fractions must be >= 0"),
    (dict(fractions=[0.5, np.inf]), ValueError, "fractions must be finite"),
    (dict(fractions=[0.5, 0.6]), ValueError, "fractions must sum to 1"),
    (dict(fractions=[0.2, 0.3, 0.5]), ValueError, "fractions must have one entry per class"),
    (dict(Gamma=-1.0), ValueError, "Gamma must be a finite number >= 0"),
    (dict(Gamma=np.nan), ValueError, "Gamma must be a finite number"),
    (dict(Gamma="10"), TypeError, "Gamma must be a number"),
    (dict(cells=4), ValueError, "cells must be an integer >= 8"),
    (dict(cells=20.5), TypeError, "cells must be an integer"),
    (dict(constraint="volume"), ValueError, "constraint must be one of"),
    (dict(profile="parabolic"), ValueError, "profile must be one of"),
])
def test_bad_input_is_rejected_before_solving(kwargs, error, match):
    args = dict(diameters=[1.0, 2.0], fractions=[0.5, 0.5], Gamma=10.0)
    args.update(kwargs)
    with pytest.raises(error, match=match):
        solve_steady(**args)


def test_fractions_within_tolerance_are_renormalised():
    """The mass constraint holds the fractions divided by their sum (closed form): measured
    5.6e-17."""
    with pytest.warns(UserWarning, match="renormalised"):
        r = solve_steady([1.0, 2.0], [0.5, 0.5 + 1e-9], Gamma=10.0)
    np.testing.assert_allclose(r.phi.mean(axis=1), np.array([0.5, 0.5 + 1e-9]) / (1 + 1e-9),
                               rtol=0, atol=1e-14)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["lognormal", "normal", "uniform", "exponential", "triangle",
                                  "gamma"])
def test_default_resolution_accuracy_bar_table1(name):
    """The bar for every Table 1 distribution (ranges of paper.TABLE1, size ratios up to
    80), 50 classes, Gamma = 200, against the same scheme on 8x finer cells (not
    independent; second order, so the reference error is 1/64 of the error measured).
    Measured L1 2.5e-3 (lognormal), 4.8e-3 (normal), 4.6e-3 (uniform), 6.3e-3
    (exponential), 4.1e-3 (triangle), 6.5e-3 (gamma): the bar 0.01 is within 4x of each."""
    from fipy_seg.base.paper import TABLE1

    c = bin_distribution(distribution(name), 50, *TABLE1[name])
    r = solve_steady(c, None, Gamma=200.0, constraint="flux")
    cells = r.z.size
    ref = solve_steady(c, None, Gamma=200.0, constraint="flux", cells=8 * cells).phi
    ref = ref.reshape(50, cells, 8).mean(axis=2)
    assert np.abs(r.phi - ref).sum(axis=0).max() < 0.01


FIGURE3_SIZES = distribution("lognormal", sigma=0.3)


def figure3_bins(n):
    """Figure 3's log-normal, sigma = 0.3 on 0.5-2 d0, in n bins."""
    return bin_distribution(FIGURE3_SIZES, n, a_min=0.5, a_max=2.0)


@pytest.mark.parametrize("bins, gamma, sum_tol", [
    (20, 5000.0, 2e-15),                                          # measured 4.4e-16
    pytest.param(20, 1e4, 2e-15, marks=pytest.mark.slow),         # measured 4.4e-16
    pytest.param(50, 5000.0, 1e-14, marks=pytest.mark.slow),      # measured 3.6e-15 (Krylov)
])
def test_strong_segregation_converges_with_the_invariants(bins, gamma, sum_tol):
    """Issue 19: these calls (layer Peclet numbers 940-1900, classes falling below 1e-300)
    gave no answer in 120 s. Every grid of the sequence now solves Gamma in proportion to its
    cells from the coarser grid's solution extrapolated in Gamma, one Newton solve per grid
    (measured: 33, 37 and 31 Newton iterations on 6, 7 and 7 grids). The exact invariants of
    the scheme: the mass constraint (measured 1.8e-16, 5.6e-17, 6.2e-17), sum 1, bounds; the
    mean diameter rises towards the surface."""
    c = figure3_bins(bins)
    r = solve_steady(c, None, Gamma=gamma)
    assert r.diagnostics["residual"] < 1e-10 and r.diagnostics["continuation_steps"] == 0
    np.testing.assert_allclose(r.phi.mean(axis=1), c.fractions, rtol=0, atol=1e-15)
    np.testing.assert_allclose(r.phi.sum(axis=0), 1.0, rtol=0, atol=sum_tol)
    assert r.phi.min() >= 0 and r.phi.max() <= 1
    assert np.all(np.diff(r.mean_diameter) > 0)


def test_bidisperse_at_gamma_1e5_against_the_closed_form():
    """Issue 19's bidisperse call (P = Gamma |S_12| = 18000: the two layers meet in an
    interface 1/P = 5.5e-5 thick). The default grid has a cell Peclet number of 1 (18024
    cells, 11 grids); against the closed form (independent) the error is largest in the
    interface (measured 0.0117) and 3.5e-6 on average over the depth; the mass constraint
    (measured 1.1e-16), sum 1 (2.2e-16) and the bounds (max 1 + 2.2e-16) hold to round-off."""
    a, m, gamma = [1.0, 2.0], 0.5, 1e5
    r = solve_steady(a, [m, 1 - m], Gamma=gamma)
    assert r.z.size == 18024 and r.diagnostics["residual"] < 1e-10
    err = np.abs(r.phi[0] - bidisperse_exact(r.z + 1, m, gamma * abs(s_matrix(a)[0, 1])))
    assert err.max() < 0.015 and err.mean() < 5e-6
    np.testing.assert_allclose(r.phi.mean(axis=1), [m, 1 - m], rtol=0, atol=1e-15)
    np.testing.assert_allclose(r.phi.sum(axis=0), 1.0, rtol=0, atol=1e-15)
    assert r.phi.min() >= 0 and r.phi.max() <= 1 + 1e-15


@pytest.mark.slow
def test_strong_segregation_converges_at_second_order():
    """Refining the issue's grids. 20 classes at Gamma = 5000, against the same scheme on 2x
    and 4x the default 944 cells (not independent): L1 distances 6.4e-4 and 1.6e-4, order
    2.00, so the default grid's L1 error is about 8.5e-4 (Richardson), below the bar 0.01.
    Bidisperse at Gamma = 1e5 against the closed form (independent): max errors 0.0117 and
    0.0030 on 18024 and 36048 cells, order 1.97."""
    c = figure3_bins(20)
    phi = [solve_steady(c, None, Gamma=5000.0, cells=cells).phi for cells in (944, 1888, 3776)]
    d12 = np.abs(phi[1].reshape(20, 944, 2).mean(axis=2) - phi[0]).sum(axis=0).max()
    d24 = np.abs(phi[2].reshape(20, 1888, 2).mean(axis=2) - phi[1]).sum(axis=0).max()
    assert 1.8 < np.log2(d12 / d24) < 2.2, (d12, d24)
    assert d12 * 4 / 3 < 1e-3
    a, m, gamma = [1.0, 2.0], 0.5, 1e5
    errors = []
    for cells in (18024, 36048):
        r = solve_steady(a, [m, 1 - m], Gamma=gamma, cells=cells)
        exact = bidisperse_exact(r.z + 1, m, gamma * abs(s_matrix(a)[0, 1]))
        errors.append(np.abs(r.phi[0] - exact).max())
    assert 1.8 < np.log2(errors[0] / errors[1]) < 2.2, errors


def test_a_coarse_grid_at_strong_segregation_falls_back_to_continuation():
    """10 classes at Gamma = 5000 on 100 cells (cell Peclet number 9, asked for): the 50-cell
    solution does not converge on 100 cells, so the continuation drops it and climbs in Gamma
    from the 25-cell one (measured: one state dropped, 12 extra Gamma steps). It ends on the
    scheme's solution: residual below the tolerance, the mass constraint (measured 2.8e-17),
    sum 1 (2.2e-16), bounds."""
    c = figure3_bins(10)
    r = solve_steady(c, None, Gamma=5000.0, cells=100)
    assert r.diagnostics["residual"] < 1e-10 and r.diagnostics["grids"] == 3
    np.testing.assert_allclose(r.phi.mean(axis=1), c.fractions, rtol=0, atol=1e-15)
    np.testing.assert_allclose(r.phi.sum(axis=0), 1.0, rtol=0, atol=1e-15)
    assert r.phi.min() >= 0 and r.phi.max() <= 1


@pytest.mark.parametrize("coupled, atol", [(True, 2e-15),     # measured 7.8e-16
                                            (False, 2e-16)])   # measured 5.6e-17
def test_bordered_steps_solve_the_plain_newton_system(coupled, atol):
    """The banded form with running masses solves the Newton step's system of face blocks and
    dense constraint rows: against numpy's dense solve of that system (independent), for
    dense n x n face blocks and for diagonal ones (the Krylov preconditioner)."""
    rng = np.random.default_rng(7)
    n, cells = 3, 9
    faces = cells - 1
    mass = rng.uniform(0.5, 1.5, cells) / cells
    # like the fluxes' derivatives: diffusion, 1/h = cells, on the diagonal
    own = np.eye(n) if coupled else np.ones(n)
    lower = cells * own + rng.normal(size=(faces, *own.shape))
    upper = -cells * own + rng.normal(size=(faces, *own.shape))
    blocks = (lambda x: x) if coupled else (lambda x: np.apply_along_axis(np.diag, 1, x))
    plain = np.zeros((n * cells, n * cells))
    for f in range(faces):
        plain[f * n:(f + 1) * n, f * n:(f + 1) * n] = blocks(lower)[f]
        plain[f * n:(f + 1) * n, (f + 1) * n:(f + 2) * n] = blocks(upper)[f]
    for i in range(n):
        plain[faces * n + i, i::n] = mass
    rhs = rng.normal(size=n * cells)
    step = BorderedSteps(n, cells, mass, coupled).factor(lower, upper)(rhs)
    np.testing.assert_allclose(step, np.linalg.solve(plain, rhs), rtol=0, atol=atol)


def test_krylov_path_equals_direct_for_two_classes_and_converges_at_second_order():
    """method="krylov" shares one fitted weight per face: for two classes that is exactly the
    pair weight, so both methods solve the same equations, each to the Newton tolerance
    (scaled residual 1e-10; measured 1.7e-11 apart, the Krylov steps inexact). For 20
    classes, against the same scheme on 800 cells (not independent): L1 errors 6.2e-3,
    1.6e-3, 3.8e-4 at 50, 100, 200 cells, order 2.01; there the direct path (pair weights,
    another second-order scheme) is 2.7e-4 from it, below 2 x 3.8e-4 + 1e-3 = 1.8e-3."""
    d = solve_steady([1.0, 2.0], [0.3, 0.7], Gamma=100.0, cells=80)
    k = solve_steady([1.0, 2.0], [0.3, 0.7], Gamma=100.0, cells=80, method="krylov")
    np.testing.assert_allclose(k.phi, d.phi, rtol=0, atol=1e-10)
    c = bin_distribution(distribution("lognormal", sigma=0.3), 20, 0.5, 2.0)
    ref = solve_steady(c, None, Gamma=175.0, cells=800, method="krylov").phi
    cells = [50, 100, 200]
    errors = []
    for n in cells:
        r = solve_steady(c, None, Gamma=175.0, cells=n, method="krylov")
        # invariants, round-off: measured 4.4e-16 and 9.7e-17
        np.testing.assert_allclose(r.phi.sum(axis=0), 1.0, rtol=0, atol=1e-14)
        np.testing.assert_allclose(r.phi.mean(axis=1), c.fractions, rtol=0, atol=1e-14)
        errors.append(np.abs(r.phi - ref.reshape(20, n, -1).mean(axis=2)).sum(axis=0).max())
    assert 1.8 < observed_order(cells, errors) < 2.3, errors
    direct = solve_steady(c, None, Gamma=175.0, cells=200).phi
    assert np.abs(solve_steady(c, None, Gamma=175.0, cells=200, method="krylov").phi
                  - direct).sum(axis=0).max() < 2 * errors[-1] + 1e-3


def test_krylov_steps_keep_each_class_mass_and_the_sum_exact():
    """The inexact Krylov step's correction (``_exact_sum``), against the step's linear
    system itself (the Jacobian-vector product of ``linearization`` and the constraint
    rows): for a random step and residual at a random phi, the corrected step's face rows
    summed over the classes and its constraint rows are those of an exact solve, J step =
    -res, to round-off (measured 2.9e-14 against face sums up to 5, and 3.3e-16); the
    correction has the form phi_i,k (alpha_i + e_k) (third singular value 6e-16 of the
    largest entry); a step that meets them already is unchanged (7.2e-16). A class absent
    from every cell gets a zero step (exactly) and the others their exact constraints
    (2.2e-16) and face sums (4.1e-14). Where D vanishes on a face the step is returned as it
    is."""
    rng = np.random.default_rng(3)
    n, cells = 6, 30
    system = KrylovZeroFluxSystem(np.linspace(1.0, 2.0, n), 0.26, np.full(n, 1.0 / n), 50.0,
                                  lambda z: np.ones_like(z), np.ones_like, cells,
                                  diffusivity=lambda z: 1.0 + 0.5 * z)
    mass = system.h * system.weights

    def rows(phi, step):
        """J step: (face rows summed over the classes, constraint rows)."""
        change = system.linearization(phi)[0](step)
        return change.sum(axis=0), step @ mass

    phi = rng.uniform(0.1, 1.0, (n, cells))
    phi /= phi.sum(axis=0)
    step, res = rng.normal(size=(n, cells)), rng.normal(size=n * cells)
    out = system._exact_sum(phi, step, res)
    faces, constraints = rows(phi, out)
    np.testing.assert_allclose(faces, -res[: n * (cells - 1)].reshape(cells - 1, n).sum(axis=1),
                               rtol=0, atol=3e-13)
    np.testing.assert_allclose(constraints, -res[n * (cells - 1):], rtol=0, atol=3e-15)
    ratio = (out - step) / phi
    assert np.linalg.svd(ratio - ratio.mean(), compute_uv=False)[2] < 1e-14 * np.abs(ratio).max()
    np.testing.assert_allclose(system._exact_sum(phi, out, res), out, rtol=0, atol=1e-14)
    # class 2 absent everywhere: its own equations are homogeneous, its exact step 0
    phi[2] = 0.0
    phi /= phi.sum(axis=0)
    res[n * (cells - 1) + 2] = 0.0
    res[2: n * (cells - 1): n] = 0.0
    out = system._exact_sum(phi, step, res)
    assert not np.any(out[2])
    faces, constraints = rows(phi, out)
    np.testing.assert_allclose(faces, -res[: n * (cells - 1)].reshape(cells - 1, n).sum(axis=1),
                               rtol=0, atol=4e-13)
    np.testing.assert_allclose(constraints, -res[n * (cells - 1):], rtol=0, atol=3e-15)
    # no diffusion on the lower half's faces: the sum is not fixed across them, and the
    # step is left as it is
    dry = KrylovZeroFluxSystem(np.linspace(1.0, 2.0, n), 0.26, np.full(n, 1.0 / n), 50.0,
                               lambda z: np.ones_like(z), np.ones_like, cells,
                               diffusivity=lambda z: np.maximum(z + 0.5, 0.0))
    assert np.array_equal(dry._exact_sum(phi, step, res), step)


def test_krylov_solves_a_mixture_with_an_absent_class():
    """A class of fraction 0 (allowed) stays absent, and the Krylov path solves the others
    as the direct path does (three classes: one weight per face is the pair weight of the
    one pair left, measured 1.4e-12 apart; the invariants to round-off, 2.2e-16)."""
    f = np.array([0.3, 0.0, 0.7])
    k = solve_steady(np.linspace(1.0, 2.0, 3), f, Gamma=50.0, cells=60, method="krylov")
    d = solve_steady(np.linspace(1.0, 2.0, 3), f, Gamma=50.0, cells=60, method="direct")
    np.testing.assert_allclose(k.phi, d.phi, rtol=0, atol=1e-11)
    assert k.phi[1].max() < 1e-300
    np.testing.assert_allclose(k.phi.sum(axis=0), 1.0, rtol=0, atol=2e-15)
    np.testing.assert_allclose(k.phi.mean(axis=1), f, rtol=0, atol=2e-15)


def test_the_coarsest_grid_starts_from_the_fixed_point():
    """solve_zero_flux's first Newton solve, on the coarsest grid, starts from the
    frozen-coefficient fixed point's iterates from well mixed, stopping at the first that has
    no next one (``_fixed_point_guess``). Recorded at the solves themselves: at Gamma 200 on
    the 19-cell grid of 50 classes the first iterate exists and the second does not, so the
    start is ``fixed_point`` of the well-mixed state, to the bit; the finer grids start from
    prolonged solutions."""
    from fipy_seg.schemes import chute_cells

    c = bin_distribution(distribution("lognormal", sigma=0.3), 50, 0.5, 2.0)
    starts = []
    newton = chute_cells.ZeroFluxSystem.newton

    def recording(self, phi0, tol, max_iter):
        starts.append((self, np.array(phi0)))
        return newton(self, phi0, tol, max_iter)

    chute_cells.ZeroFluxSystem.newton = recording
    try:
        solve_steady(c, None, Gamma=200.0, method="krylov")
    finally:
        chute_cells.ZeroFluxSystem.newton = newton
    system, first = starts[0]
    mixed = np.repeat(c.fractions[:, None], system.cells, axis=1)
    once = system.fixed_point(mixed)
    assert system.cells == 19 and system.fixed_point(once) is None
    np.testing.assert_array_equal(first, once)
    assert [s.cells for s, _ in starts[1:]] == [38, 76, 152]


def test_krylov_needs_the_default_law():
    from fipy_seg import TabulatedLaw

    a = [1.0, 2.0]
    with pytest.raises(ValueError, match="method='krylov' needs the default law"):
        solve_steady(a, [0.5, 0.5], Gamma=10.0, law=TabulatedLaw(a, s_matrix(a)), method="krylov")
    with pytest.raises(ValueError, match="method must be one of"):
        solve_steady(a, [0.5, 0.5], Gamma=10.0, method="lu")


def test_gmres_helper_solves_a_nonsymmetric_system():
    from fipy_seg.linalg.newton import gmres

    rng = np.random.default_rng(2)
    a = np.eye(60) * 4 + rng.normal(scale=0.3, size=(60, 60))
    b = rng.normal(size=60)
    x, its = gmres(lambda v: a @ v, lambda v: v / 4, b, 1e-12)
    # asked for 1e-12 relative: measured 8.6e-13, in 36 iterations (at most 60, the size)
    assert np.linalg.norm(a @ x - b) <= 5e-12 * np.linalg.norm(b) and its <= 60


def test_gmres_on_long_vectors_keeps_its_basis_between_solves_without_mixing_them():
    """Vectors long enough for GMRES's kept buffers (newton._bases): a solve that outgrows
    the first 16 basis vectors, against scipy's sparse LU (independent: measured 5.7e-10 of
    max |x| in 22 iterations); then a long solve of another size and the first again, the
    same to the bit and sharing no memory with the first's answer; and a solve whose
    preconditioner is itself a GMRES solve of the same size (each with its own bases)."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    from fipy_seg.linalg.newton import _KEPT_FROM, gmres

    def system(size, seed):
        rng = np.random.default_rng(seed)
        main = 2.0 + rng.random(size)
        a = sp.diags([np.full(size - 1, -0.9), main, np.full(size - 1, 0.8)], [-1, 0, 1],
                     format="csr")
        return a, main, rng.normal(size=size)

    a, main, b = system(_KEPT_FROM + 1000, 3)
    x, its = gmres(lambda v: a @ v, lambda v: v / main, b, 1e-10)
    first = x.copy()
    expect = spsolve(a.tocsc(), b)
    assert 16 < its <= 40
    assert np.abs(x - expect).max() <= 5e-9 * np.abs(expect).max()
    other, d_other, b_other = system(_KEPT_FROM + 10, 4)
    gmres(lambda v: other @ v, lambda v: v / d_other, b_other, 1e-10)
    again, its_again = gmres(lambda v: a @ v, lambda v: v / main, b, 1e-10)
    assert its_again == its and np.array_equal(again, first) and np.array_equal(x, first)
    assert not np.shares_memory(x, again)
    # nested: the outer preconditioner an inner GMRES on a to 1e-4 (measured: 3 outer
    # iterations, 5.7e-13 of max |x| off; with one basis shared, no convergence in 200)
    inner = lambda v: gmres(lambda u: a @ u, lambda u: u / main, v, 1e-4)[0]  # noqa: E731
    nested, its_nested = gmres(lambda v: a @ v, inner, b, 1e-10)
    assert its_nested <= 6
    assert np.abs(nested - expect).max() <= 5e-9 * np.abs(expect).max()
