"""The FiPy transient and marching chute solvers: invariants and agreement with the steady solver."""

import numpy as np
import pytest

from fipy_seg.chute import solve_marching, solve_periodic, solve_steady

A, F = [1.0, 1.5, 2.0], [0.3, 0.4, 0.3]


@pytest.fixture(scope="module")
def periodic():
    return solve_periodic(A, F, 30.0, cells=40, record=True, progress=False)


@pytest.fixture(scope="module")
def marching():
    return solve_marching(A, F, 30.0, cells=40, dx_max=0.01, progress=False)


def test_periodic_conserves_each_class_and_the_mixture(periodic):
    mass = periodic.history.mean(axis=2)                      # (steps, n)
    np.testing.assert_allclose(mass, np.broadcast_to(F, mass.shape), rtol=1e-10, atol=0)
    np.testing.assert_allclose(periodic.history.sum(axis=1), 1.0, atol=1e-10)
    assert periodic.history.min() >= 0 and periodic.history.max() <= 1
    assert periodic.diagnostics["mass_error"] < 1e-10
    assert periodic.diagnostics["solver_suite"] == "scipy"


def test_periodic_reaches_the_mass_constrained_steady_state(periodic):
    steady = solve_steady(A, F, 30.0, "mass", cells=40)
    assert periodic.diagnostics["steady"]
    np.testing.assert_allclose(periodic.phi, steady.phi, atol=1e-7)


def test_marching_conserves_flux_and_reaches_the_flux_constrained_steady_state(marching):
    steady = solve_steady(A, F, 30.0, "flux", cells=40)
    u = 1 + marching.z
    flux = marching.history @ u / u.sum()                       # (steps, n)
    np.testing.assert_allclose(flux, np.broadcast_to(F, flux.shape), rtol=1e-10, atol=0)
    np.testing.assert_allclose(marching.history.sum(axis=1), 1.0, atol=1e-10)
    np.testing.assert_allclose(marching.phi, steady.phi, atol=1e-7)
    assert marching.history_name == "x" and np.all(np.diff(marching.history_axis) > 0)


def test_development_length_is_where_the_profile_is_95_percent_developed(marching):
    steady = solve_steady(A, F, 30.0, "flux", cells=40).phi
    x95 = marching.diagnostics["development_length"]
    d = np.array([np.abs(f - steady).sum(axis=0).max() for f in marching.history])
    d /= d[0]
    x = marching.history_axis
    assert 0 < x95 < x[-1]
    assert np.all(d[x < x95 - 0.011] > 0.05) and np.all(d[x > x95 + 0.011] < 0.05)
    # refining the march moves it by less than the step
    finer = solve_marching(A, F, 30.0, cells=40, dx_max=0.0025, x_end=2 * x95, steady_tol=None,
                           progress=False)
    assert abs(finer.diagnostics["development_length"] - x95) < 0.01


def test_transient_with_b_zero_stays_mixed():
    r = solve_periodic(A, F, 30.0, cells=20, B=0.0, t_end=0.05, steady_tol=None, progress=False)
    np.testing.assert_allclose(r.phi, np.array(F)[:, None] * np.ones(20), atol=1e-13)


def test_physics_modules_do_not_import_fipy():
    import subprocess
    import sys

    code = ("import sys; import fipy_seg.percolation, fipy_seg.sizes, fipy_seg.kinematics, "
            "fipy_seg.pairflux, fipy_seg.steady1d, fipy_seg.steady2d; "
            "assert 'fipy' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)
