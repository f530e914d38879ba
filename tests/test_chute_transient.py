"""The chute transients (periodic and marching down the slope) on both engines: invariants,
the steady states they reach (the direct solver's discrete solution), and each other."""

import numpy as np
import pytest

from fipy_seg.geometries.chute import solve_marching, solve_periodic, solve_steady

A, F = [1.0, 1.5, 2.0], [0.3, 0.4, 0.3]


@pytest.fixture(scope="module")
def periodic():
    return solve_periodic(A, F, Gamma=30.0, cells=40, record=True, progress=False)


@pytest.fixture(scope="module")
def marching():
    return solve_marching(A, F, Gamma=30.0, cells=40, progress=False)


def test_periodic_conserves_each_class_and_the_mixture(periodic):
    """Conservation law (exact for the scheme; measured 1e-15): mass of every class."""
    mass = periodic.history.mean(axis=2)                      # (steps, n)
    np.testing.assert_allclose(mass, np.broadcast_to(F, mass.shape), rtol=1e-13, atol=0)
    np.testing.assert_allclose(periodic.history.sum(axis=1), 1.0, atol=1e-12)
    assert periodic.history.min() >= 0 and periodic.history.max() <= 1 + 1e-12
    assert periodic.diagnostics["mass_error"] < 1e-13
    assert periodic.diagnostics["solver_suite"] == "none (FiPy not used)"


def test_periodic_reaches_the_mass_constrained_steady_state(periodic):
    """Same scheme, steady solve (measured 6e-11)."""
    steady = solve_steady(A, F, Gamma=30.0, constraint="mass", cells=40)
    assert periodic.diagnostics["steady"] and periodic.diagnostics["final_rate"] < 1e-9
    np.testing.assert_allclose(periodic.phi, steady.phi, atol=1e-9)


def test_marching_conserves_flux_and_reaches_the_flux_constrained_steady_state(marching):
    steady = solve_steady(A, F, Gamma=30.0, constraint="flux", cells=40)
    u = 1 + marching.z
    flux = marching.history @ u / u.sum()                       # (steps, n)
    np.testing.assert_allclose(flux, np.broadcast_to(F, flux.shape), rtol=1e-12, atol=0)
    np.testing.assert_allclose(marching.history.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(marching.phi, steady.phi, atol=1e-9)
    assert marching.history_name == "x" and np.all(np.diff(marching.history_axis) > 0)


def test_development_length_converges_under_step_refinement(marching):
    """The 95 % development length of the adaptive march (default rtol 1e-3) and of a march
    with steps 100 times tighter agree to 1 %."""
    x95 = marching.diagnostics["development_length"]
    assert 0 < x95 < marching.history_axis[-1]
    finer = solve_marching(A, F, Gamma=30.0, cells=40, rtol=1e-5, x_end=2 * x95, steady_tol=None,
                           progress=False)
    assert finer.diagnostics["development_length"] == pytest.approx(x95, rel=0.01)


def test_transient_with_b_zero_stays_mixed():
    r = solve_periodic(A, F, Gamma=30.0, cells=20, B=0.0, t_end=0.05, steady_tol=None,
    progress=False)
    np.testing.assert_allclose(r.phi, np.array(F)[:, None] * np.ones(20), atol=1e-13)


def test_second_order_in_time():
    """The TR-BDF2 steps: halving a fixed step cuts the error at t = 0.02 by about 4 (the
    reference is the same march with steps 16 times smaller)."""
    def run(dt):
        return solve_periodic(A, F, Gamma=30.0, cells=20, t_end=0.02, steady_tol=None, dt0=dt,
                              dt_max=dt, rtol=1.0, atol=1.0, progress=False).phi
    ref = run(0.02 / 256)
    errors = [np.abs(run(0.02 / k) - ref).max() for k in (4, 8, 16)]
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all((rates > 1.8) & (rates < 2.3)), (errors, rates)


@pytest.mark.fipy
@pytest.mark.parametrize("method", ["direct", "krylov"])
def test_the_fipy_engine_reaches_the_same_steady_state(method):
    """Two engines, one discretisation: the FiPy sweeps and the TR-BDF2 engine end on the
    direct solver's steady state (measured 1e-11 apart)."""
    steady = solve_steady(A, F, Gamma=30.0, constraint="mass", cells=24, method=method)
    numpy = solve_periodic(A, F, Gamma=30.0, cells=24, method=method, progress=False)
    fipy = solve_periodic(A, F, Gamma=30.0, cells=24, method=method, engine="fipy", dt_max=0.05,
                          progress=False)
    np.testing.assert_allclose(numpy.phi, steady.phi, atol=1e-9)
    np.testing.assert_allclose(fipy.phi, numpy.phi, atol=1e-8)
    assert fipy.diagnostics["engine"] == "fipy" and fipy.diagnostics["solver_suite"] == "scipy"
