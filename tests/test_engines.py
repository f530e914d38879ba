"""One discretisation, two stage solvers: the numpy engine and FiPy solve the same equations
and take the same TR-BDF2 steps.

Each engine builds its equations from the problem's one set of scheme arrays
(:meth:`LayerProblem.fluxes`); these tests compare the two engines with each other (the same
scheme, two independent solvers: FiPy's terms and sweeps against the numpy residual and
Newton), not with an exact solution; the verification against closed forms and the
independent references lives beside each geometry's tests.
"""

import math

import numpy as np
import pytest

from fipy_seg.base.paper import CONE, FIGURE1_HEAP
from fipy_seg.geometries import chute, cone, heap
from fipy_seg.geometries.fed_layer import LayerTransient, _fipy_system
from fipy_seg.physics.closures import ShearDiffusion, TabulatedB
from fipy_seg.schemes.flowing_layer import LayerFluxes
from fipy_seg.stepping.engines import FipyEngine, NumpyEngine
from fipy_seg.stepping.settings import MarchSettings

A = [1e-3, 2e-3, 3e-3]
FEED = [0.2, 0.3, 0.5]


def _random_state(problem, seed=1):
    g = problem.geometry
    y = np.random.default_rng(seed).random((3, g.nz, g.nx))
    return y / y.sum(axis=0)


def _residuals(problem, y, t=0.0):
    numpy = LayerTransient(problem, 1e-10).residual(y, t)
    fipy = _fipy_system(problem, FipyEngine()).residual(y, t)
    return numpy, fipy


@pytest.mark.fipy
@pytest.mark.parametrize("make", [
    lambda: heap.HeapProblem(A, FEED, **FIGURE1_HEAP, nx=24, nz=6),
    lambda: cone.ConeProblem(A, FEED, **CONE, nr=24, nz=6)], ids=["heap", "cone"])
def test_the_fipy_terms_have_the_numpy_residual(make):
    """FiPy's L c - b of every class equals the numpy scheme's R(c) on a random state of the
    graded grids (46 x 23 heap, 57 x 45 cone): measured 6e-15 and 1.1e-14 of max |R|."""
    p = make()
    numpy, fipy = _residuals(p, _random_state(p))
    assert np.abs(numpy - fipy).max() <= 1e-13 * np.abs(numpy).max()


@pytest.mark.fipy
@pytest.mark.parametrize("make, bound", [
    (lambda: heap.HeapProblem(A, FEED, **FIGURE1_HEAP, nx=24, nz=6), 3),
    (lambda: cone.ConeProblem(A, FEED, **CONE, nr=24, nz=6), 4)], ids=["heap", "cone"])
def test_a_fed_layer_stage_converges_in_a_few_newton_sweeps(make, bound):
    """The face values along the layer are in the implicit system, so each FiPy sweep is a
    full Newton step: a stage of 1e-3 s from the feed everywhere (graded 46 x 23 heap,
    57 x 45 cone) converges quadratically, in 3 and 4 sweeps (measured; with the earlier
    deferred correction 17, and no convergence in 60), to the numpy engine's stage solution
    (measured 3e-16 and 7e-15 apart). The cone's sweeps stop on the estimated distance to the
    stage (changes 0.29, 3.1e-2, 1.2e-4, 1.1e-9: 1e-14 to come), where its last change alone,
    above the sweep tolerance 1e-10, asked for a fifth sweep."""
    p = make()
    fipy = _fipy_system(p, FipyEngine())
    numpy = LayerTransient(p, 1e-12)
    old = np.broadcast_to(np.asarray(FEED)[:, None, None], fipy.mass.shape)
    sigma = 1e3
    changes = []
    change = fipy.problem.max_change
    fipy.problem.max_change = lambda before: changes.append(change(before)) or changes[-1]
    c = fipy.stage(sigma, sigma * fipy.mass * old, old, 0.0)
    assert len(changes) == fipy.sweeps <= bound
    assert all(b <= a**2 for a, b in zip(changes[:-1], changes[1:]) if a > 1e-7)
    expected = numpy.stage(sigma, sigma * numpy.mass * old, old, 0.0)
    assert np.abs(c - expected).max() <= 1e-12


LOCAL = dict(diffusion=ShearDiffusion(),
             segregation=TabulatedB([0.26, 0.41, 0.66], [0.091, 0.063, 0.039]))
"""Closures that follow the flow: D and b differ from face to face."""
HEAP_FLOW = {k: v for k, v in FIGURE1_HEAP.items() if k != "D"}


@pytest.mark.fipy
@pytest.mark.parametrize("make", [
    lambda: heap.HeapProblem(A, FEED, **HEAP_FLOW, **LOCAL, nx=24, nz=6),
    lambda: cone.ConeProblem(A, FEED, **{k: v for k, v in CONE.items() if k != "D"}, **LOCAL,
                             nr=24, nz=6)], ids=["heap", "cone"])
def test_the_fipy_terms_have_the_numpy_residual_with_closures_per_face(make):
    """With D and the segregation factor b varying from face to face (the same face arrays,
    mapped onto FiPy's faces), FiPy's L c - b is the numpy R(c) on a random state: measured
    4.0e-16 and 3.2e-16 of max |R| (32 x 6 heap, 32 x 6 cone)."""
    p = make()
    numpy, fipy = _residuals(p, _random_state(p))
    assert np.abs(numpy - fipy).max() <= 4e-15 * np.abs(numpy).max()


@pytest.mark.fipy
def test_the_engines_agree_through_a_stop_with_closures_per_face():
    """12 x 5 heap with the closures that follow the flow, fed for 0.3 s and then stopped
    (D and the shear vanish): the same steps, the fields within the stage tolerances (both
    1e-10, every numpy stage solved to it: ``settle=0``) carried through them (measured
    1.9e-10), and on FiPy too the standing layer keeps its field (measured 0 apart from
    0.3 s to 1 s)."""
    run = dict(**HEAP_FLOW, **LOCAL, nx=12, nz=5, grading="uniform",
               rate=lambda t: 1.0 if t < 0.3 else 0.0, t_end=1.0, breakpoints=(0.3,),
               output_every=0.3, record=True, progress=False)
    numpy = heap.solve_transient(A, FEED, **run, tol=1e-10, settle=0.0)
    fipy = heap.solve_transient(A, FEED, **run, engine="fipy")
    assert fipy.diagnostics["steps"] == numpy.diagnostics["steps"]
    np.testing.assert_allclose(fipy.phi, numpy.phi, rtol=0, atol=2e-9)
    assert np.abs(fipy.history[-1] - fipy.history[1]).max() <= 1e-14


class _DoubledShear(heap.HeapGeometry):
    """A heap whose scheme arrays carry twice the shear rate (one function changed)."""

    def fluxes(self, rate: float = 1.0) -> LayerFluxes:
        f = super().fluxes(rate)
        return LayerFluxes(f.qx, f.qz, f.area_z, f.volume, f.dz, 2 * f.shear, f.widths)


@pytest.mark.fipy
def test_changing_the_scheme_arrays_changes_both_engines_alike(monkeypatch):
    """Both engines take their coefficients from ``geometry.fluxes`` and nothing else: with
    the shear doubled there, both residuals move, by the same amount (to 1e-13 of it)."""
    base = heap.HeapProblem(A, FEED, **FIGURE1_HEAP, nx=12, nz=5, grading="uniform")
    y = _random_state(base)
    before = _residuals(base, y)
    monkeypatch.setattr(heap, "HeapGeometry", _DoubledShear)
    doubled = heap.HeapProblem(A, FEED, **FIGURE1_HEAP, nx=12, nz=5, grading="uniform")
    after = _residuals(doubled, y)
    change = after[0] - before[0]
    assert np.abs(change).max() > 0.1 * np.abs(before[0]).max()
    np.testing.assert_allclose(after[1] - before[1], change, rtol=0,
                               atol=1e-13 * np.abs(before[0]).max())


def _switch(t):
    return [0.6, 0.3, 0.1] if t < 0.5 else [0.1, 0.3, 0.6]


@pytest.mark.fipy
def test_the_two_engines_take_the_same_steps_through_a_feed_switch():
    """20 x 6 heap, 0.6 s with a composition switch at 0.5 s: the same accepted and
    rejected steps, the fields within 1e-8 (measured 7e-11: the stage tolerances, both 1e-10
    here, every numpy stage solved to it, carried through the steps; 9.6e-9 with the numpy
    stages at their default 1e-8, 4e-7 with the first stages settling, the default),
    the bed and the fed volume alike."""
    run = dict(**FIGURE1_HEAP, t_end=0.6, nx=20, nz=6, grading="uniform", breakpoints=(0.5,),
               output_every=0.3, progress=False)
    numpy = heap.solve_transient(A, _switch, **run, tol=1e-10, settle=0.0)
    fipy = heap.solve_transient(A, _switch, **run, engine="fipy")
    for key in ("steps", "rejected_steps"):
        assert fipy.diagnostics[key] == numpy.diagnostics[key]
    np.testing.assert_allclose(fipy.phi, numpy.phi, rtol=0, atol=1e-8)
    np.testing.assert_allclose(fipy.bed.phi, numpy.bed.phi, rtol=0, atol=1e-8)
    np.testing.assert_allclose(fipy.diagnostics["fed_volume"], numpy.diagnostics["fed_volume"],
                               rtol=1e-12)
    assert max(map(abs, fipy.diagnostics["conservation_error"])) < 1e-12
    assert fipy.diagnostics["engine"] == "fipy" and fipy.diagnostics["solver_suite"] != "none"


@pytest.mark.slow
@pytest.mark.fipy
def test_the_engines_agree_on_the_40_by_8_heap_with_a_switch():
    """The issue's case: 40 x 8 heap, 1 s, switch at 0.5 s, the numpy stages to 1e-10 as
    FiPy's (``settle=0``): 1.2e-10 apart (measured), within the engines' stated agreement of
    1e-8."""
    run = dict(**FIGURE1_HEAP, t_end=1.0, nx=40, nz=8, grading="uniform", breakpoints=(0.5,),
               progress=False)
    numpy = heap.solve_transient(A, _switch, **run, tol=1e-10, settle=0.0)
    fipy = heap.solve_transient(A, _switch, **run, engine="fipy")
    assert fipy.diagnostics["steps"] == numpy.diagnostics["steps"]
    np.testing.assert_allclose(fipy.phi, numpy.phi, rtol=0, atol=1e-8)


def test_an_option_of_the_other_engine_is_an_error():
    """max_sweeps and sweep_tol belong to the FiPy stages, tol to the numpy Newton solves:
    none is silently ignored, and an engine object holds its own settings (one given beside
    it is refused, not merged)."""
    run = dict(**FIGURE1_HEAP, t_end=0.1, nx=8, nz=4, progress=False)
    with pytest.raises(TypeError, match="max_sweeps only applies to engine='fipy'"):
        heap.solve_transient(A, FEED, **run, max_sweeps=5)
    with pytest.raises(TypeError, match="tol only applies to engine='numpy'"):
        heap.solve_transient(A, FEED, **run, engine="fipy", tol=1e-8)
    with pytest.raises(TypeError, match="tol given beside engine=NumpyEngine"):
        heap.solve_transient(A, FEED, **run, engine=NumpyEngine(), tol=1e-8)
    with pytest.raises(TypeError, match="max_sweeps only applies to engine='fipy'; this run "
                                        "uses engine=NumpyEngine"):
        heap.solve_transient(A, FEED, **run, engine=NumpyEngine(), max_sweeps=5)
    with pytest.raises(TypeError, match="unexpected keyword argument 'tol'"):
        MarchSettings(tol=1e-8)                          # not a setting of the controller
    with pytest.raises(ValueError, match="engine must be one of"):
        heap.solve_transient(A, FEED, **run, engine="petsc")
    for bad, match in [(dict(sweep_tol=0.0), "sweep_tol"), (dict(max_sweeps=0), "max_sweeps")]:
        with pytest.raises(ValueError, match=match):
            FipyEngine(**bad)
    with pytest.raises(ValueError, match="tol"):
        NumpyEngine(tol=-1.0)
    with pytest.raises(TypeError, match="settle only applies to engine='numpy'"):
        heap.solve_transient(A, FEED, **run, engine="fipy", settle=0.0)
    for bad in (1.0, -0.1, math.nan):
        with pytest.raises(ValueError, match="settle must"):
            NumpyEngine(settle=bad)
    with pytest.raises(TypeError, match="settle=0.0 applies to heaps and cones"):
        chute.solve_periodic([1, 2], [0.5, 0.5], Gamma=10.0, cells=16, t_end=0.1,
                             settle=0.0, progress=False)


def test_an_engine_object_is_its_name_with_its_settings():
    """``engine=NumpyEngine(tol=...)`` runs what ``tol=...`` runs, to the bit, and records the
    same stage tolerance."""
    run = dict(**FIGURE1_HEAP, t_end=0.05, nx=8, nz=4, progress=False)
    by_name = heap.solve_transient(A, FEED, **run, tol=1e-10)
    by_object = heap.solve_transient(A, FEED, **run, engine=NumpyEngine(tol=1e-10))
    np.testing.assert_array_equal(by_object.phi, by_name.phi)
    assert by_object.parameters["tol"] == by_name.parameters["tol"] == 1e-10
    assert by_object.parameters["settle"] == by_name.parameters["settle"] == 0.01
    assert by_object.parameters["engine"] == "numpy"
    assert heap.solve_transient(A, FEED, **run).parameters["tol"] == 1e-8     # derived


@pytest.mark.fipy
def test_both_engines_report_the_same_diagnostics_fields():
    """One schema (``RunDiagnostics``) on every engine: the same keys, None where an engine
    has no such count (Newton iterations on FiPy, sweeps on numpy)."""
    from dataclasses import fields

    from fipy_seg.stepping.trbdf2 import RunDiagnostics

    run = dict(Gamma=5.0, cells=16, t_end=0.05, progress=False)
    numpy = chute.solve_periodic([1, 2], [0.5, 0.5], **run).diagnostics
    fipy = chute.solve_periodic([1, 2], [0.5, 0.5], **run, engine="fipy").diagnostics
    assert set(numpy) == set(fipy) >= {f.name for f in fields(RunDiagnostics)}
    assert numpy["sweeps"] is None and numpy["newton_iterations"] > 0
    assert fipy["newton_iterations"] is None and fipy["sweeps"] > 0
    assert numpy["solver_suite"].startswith("none") and fipy["solver_suite"] == "scipy"
