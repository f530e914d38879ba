"""The chute transients (periodic and marching down the slope) on both engines: invariants,
the steady states they reach (the direct solver's discrete solution), and each other. Where a
run is compared with another solve, its stages are solved to tol = 1e-10 (the default derived
from rtol and atol, 1e-8, would set the distance)."""

import numpy as np
import pytest

from fipy_seg.geometries.chute import solve_marching, solve_periodic, solve_steady

A, F = [1.0, 1.5, 2.0], [0.3, 0.4, 0.3]


@pytest.fixture(scope="module")
def periodic():
    return solve_periodic(A, F, Gamma=30.0, cells=40, record=True, tol=1e-10, progress=False)


@pytest.fixture(scope="module")
def marching():
    return solve_marching(A, F, Gamma=30.0, cells=40, tol=1e-10, progress=False)


def test_periodic_conserves_each_class_and_the_mixture(periodic):
    """Conservation law (exact for the scheme): the mass of every class, measured 2.8e-16
    relative; the classes sum to 1 to 1.1e-15."""
    mass = periodic.history.mean(axis=2)                      # (steps, n)
    np.testing.assert_allclose(mass, np.broadcast_to(F, mass.shape), rtol=1e-14, atol=0)
    np.testing.assert_allclose(periodic.history.sum(axis=1), 1.0, rtol=0, atol=1e-14)
    assert periodic.history.min() >= 0 and periodic.history.max() <= 1
    assert periodic.diagnostics["mass_error"] < 1e-14            # measured 2.2e-16
    assert periodic.diagnostics["solver_suite"] == "none (FiPy not used)"


def test_periodic_reaches_the_mass_constrained_steady_state(periodic):
    """Same discrete equations, direct steady solve (not independent): measured 3.5e-11
    apart, the transient stopping at a steady residual below 1e-9 (5.2e-10)."""
    steady = solve_steady(A, F, Gamma=30.0, constraint="mass", cells=40)
    assert periodic.diagnostics["steady"] and periodic.diagnostics["final_rate"] < 1e-9
    np.testing.assert_allclose(periodic.phi, steady.phi, rtol=0, atol=3e-10)


def test_a_run_to_steady_at_the_default_stage_tolerance_ends_steady():
    """At the default stage tolerance (1e-8 of each equation's terms) the stages also solve to
    a tenth of steady_tol per unit mass (settings.resolved_rate), so the run ends on a true
    rate below steady_tol: the residual computed afresh at the final state (not read from
    the stage equation) measured 8.7e-10 against 1e-9, the reported rate 1.1e-13 from it,
    the state 5.8e-11 from the direct steady solve (the same discrete equations). Before,
    one stage returned its guess, the run ended at t = 2.9 reporting a rate of 0 at a true
    8.5e-6, 5.6e-7 from the steady state."""
    from fipy_seg.geometries.chute import ChuteProblem

    problem = ChuteProblem(A, F, Gamma=30.0, constraint="mass")
    run = solve_periodic(A, F, Gamma=30.0, progress=False)
    cells = problem.cell_system(problem.weight(), 1e-8)
    rate = np.abs(cells.residual(run.phi) / cells.mass).max()
    assert run.diagnostics["steady"] and rate < 1e-9
    assert abs(run.diagnostics["final_rate"] - rate) < 1e-12
    steady = solve_steady(A, F, Gamma=30.0, constraint="mass", cells=problem.cells)
    np.testing.assert_allclose(run.phi, steady.phi, rtol=0, atol=5e-10)


def test_marching_conserves_flux_and_reaches_the_flux_constrained_steady_state(marching):
    """Conservation law: the flux of each class (measured 5.6e-16 relative) and the sum of
    the classes (6.7e-16); the far field is the direct steady solve with the flux constraint
    (the same discrete equations): measured 6e-10 apart."""
    steady = solve_steady(A, F, Gamma=30.0, constraint="flux", cells=40)
    u = 1 + marching.z
    flux = marching.history @ u / u.sum()                       # (steps, n)
    np.testing.assert_allclose(flux, np.broadcast_to(F, flux.shape), rtol=1e-14, atol=0)
    np.testing.assert_allclose(marching.history.sum(axis=1), 1.0, rtol=0, atol=1e-14)
    np.testing.assert_allclose(marching.phi, steady.phi, rtol=0, atol=1e-9)
    assert marching.history_name == "x" and np.all(np.diff(marching.history_axis) > 0)


def test_development_length_converges_under_step_refinement(marching):
    """The 95 % development length of the adaptive march (default rtol 1e-3) and of a march
    with steps 100 times tighter (the same scheme refined) agree to 1 % (measured 0.21 %)."""
    x95 = marching.diagnostics["development_length"]
    assert 0 < x95 < marching.history_axis[-1]
    finer = solve_marching(A, F, Gamma=30.0, cells=40, rtol=1e-5, x_end=2 * x95, steady_tol=None,
                           progress=False)
    assert finer.diagnostics["development_length"] == pytest.approx(x95, rel=0.01)


def test_transient_with_b_zero_stays_mixed():
    """Closed form: the feed everywhere (measured 0)."""
    r = solve_periodic(A, F, Gamma=30.0, cells=20, B=0.0, t_end=0.05, steady_tol=None,
                       progress=False)
    np.testing.assert_allclose(r.phi, np.array(F)[:, None] * np.ones(20), rtol=0, atol=1e-14)


def test_second_order_in_time():
    """The TR-BDF2 steps: halving a fixed step cuts the error at t = 0.02 by about 4 (the
    reference is the same march with steps 16 times smaller: not independent): errors 1.3e-4,
    3.2e-5, 8.0e-6, rates measured 1.99 and 2.02."""
    def run(dt):
        return solve_periodic(A, F, Gamma=30.0, cells=20, t_end=0.02, steady_tol=None, dt0=dt,
                              dt_max=dt, rtol=1.0, atol=1.0, progress=False).phi
    ref = run(0.02 / 256)
    errors = [np.abs(run(0.02 / k) - ref).max() for k in (4, 8, 16)]
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all((rates > 1.8) & (rates < 2.3)), (errors, rates)


@pytest.mark.fipy
@pytest.mark.parametrize("method", ["direct", pytest.param("krylov", marks=pytest.mark.slow)])
def test_the_fipy_engine_reaches_the_same_steady_state(method):
    """Two engines, one discretisation (not independent): the TR-BDF2 engine ends on the
    direct solver's steady state (measured 1.2e-11 apart, both methods), and the FiPy sweeps
    on the numpy engine's (4.6e-11). The fast tier runs the direct method to steady state
    (23 s of FiPy sweeps) and the Krylov one for 19 steps (next test)."""
    steady = solve_steady(A, F, Gamma=30.0, constraint="mass", cells=24, method=method)
    numpy = solve_periodic(A, F, Gamma=30.0, cells=24, method=method, tol=1e-10,
                           progress=False)
    fipy = solve_periodic(A, F, Gamma=30.0, cells=24, method=method, engine="fipy", dt_max=0.05,
                          progress=False)
    np.testing.assert_allclose(numpy.phi, steady.phi, rtol=0, atol=1e-10)
    np.testing.assert_allclose(fipy.phi, numpy.phi, rtol=0, atol=4e-10)
    assert fipy.diagnostics["engine"] == "fipy" and fipy.diagnostics["solver_suite"] == "scipy"


@pytest.mark.fipy
def test_the_fipy_krylov_stages_take_the_numpy_engines_steps():
    """The shared-weight (Krylov) terms on FiPy against the numpy engine's, to t = 0.2
    (19 steps; the profile has moved 0.37 from the feed): the same steps under the same error
    control, the fields measured 5.2e-12 apart (each stage to its solver tolerance)."""
    run = dict(Gamma=30.0, cells=24, method="krylov", t_end=0.2, steady_tol=None, dt_max=0.05,
               progress=False)
    numpy = solve_periodic(A, F, **run, tol=1e-10)
    fipy = solve_periodic(A, F, **run, engine="fipy")
    assert fipy.diagnostics["steps"] == numpy.diagnostics["steps"]
    np.testing.assert_allclose(fipy.phi, numpy.phi, rtol=0, atol=5e-11)
    assert np.abs(numpy.phi - np.array(F)[:, None]).max() > 0.3
