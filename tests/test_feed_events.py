"""Time-dependent results a user can trust: the TR-BDF2 controller finds feed events shorter
than a step, integrates what is fed exactly (or to ``feed_tol``), dates the bed's layers
after a pause, continues a PVD series on resume, refuses edited checkpoints, and turns runs
that cannot be done into fast answers or clear errors before any work.

Each test reproduces one report of the issue ("Time-dependent results a user can trust")
as the adversarial user phrased it; the measured values are beside the tolerances.
"""

import functools
import math
import time

import numpy as np
import pytest

from fipy_seg import heap
from fipy_seg.base.paper import FIGURE1_HEAP
from fipy_seg.geometries import fed_layer
from fipy_seg.geometries.chute import solve_periodic
from fipy_seg.geometries.fed_layer import LayerTransient
from fipy_seg.geometries.heap import HeapProblem
from fipy_seg.results.pvd import SeriesWriter, read_pvd
from fipy_seg.stepping.engines import FipyEngine, NumpyEngine
from fipy_seg.stepping.settings import MarchSettings
from fipy_seg.stepping.trbdf2 import integrate

A = [1e-3, 2e-3, 3e-3]
F = np.array([0.2, 0.3, 0.5])
Q = FIGURE1_HEAP["q"]                                  # 5.2e-4 m^2/s
RUN = dict(**FIGURE1_HEAP, nx=20, nz=6, progress=False)


def _pulse(t: float) -> float:
    """Rate factor: the feed runs for 0.3 s from t = 10 s only."""
    return 1.0 if 10 <= t < 10.3 else 0.0


def _fed(result) -> np.ndarray:
    return np.array(result.diagnostics["fed_volume"])


# -- 1. feed events shorter than a step ------------------------------------------------------

def test_a_short_rate_pulse_without_breakpoints_is_fed():
    """rate 1 on [10, 10.3) s of a 20 s run, no breakpoints: the bed was None and the fed
    volume [0, 0, 0]; now the fed volume is 0.3 q F (measured 4.0e-15 relative; the issue's
    target 1e-6) and the bed is laid from 10 s to 10.3 s."""
    r = heap.solve_transient(A, F, t_end=20.0, rate=_pulse, **RUN)
    np.testing.assert_allclose(_fed(r), 0.3 * Q * F, rtol=1e-13, atol=0)
    assert r.bed is not None
    np.testing.assert_allclose(r.bed.time[[0, -1]], [10.0, 10.3], rtol=0, atol=1e-13)  # 0
    assert max(map(abs, r.diagnostics["conservation_error"])) < 1e-13           # 4.1e-15


def test_a_composition_pulse_half_way_through_is_fed():
    """A 0.5 s composition pulse at t = 20 s of a 40 s run was fed as if it never happened;
    now the fed volume is q (40 F + 0.5 (P - F)) (measured 1.2e-15 relative)."""
    pulse = np.array([0.6, 0.3, 0.1])
    r = heap.solve_transient(A, lambda t: pulse if 20 <= t < 20.5 else F, t_end=40.0, **RUN)
    np.testing.assert_allclose(_fed(r), Q * (40 * F + 0.5 * (pulse - F)), rtol=1e-13, atol=0)


def _switch(t: float) -> list[float]:
    return [0.6, 0.3, 0.1] if t < 0.5 else [0.1, 0.3, 0.6]


def test_a_step_jump_without_breakpoints_is_located_like_a_breakpoint():
    """A composition switch at 0.5 s of 1 s without breakpoints cost 4.5e-7 of the fed
    volume (1.8e-5 per class measured before); now the jump is located to round-off and
    landed on: the fed volume is exact (1.1e-15) and the run is the run with
    ``breakpoints=0.5`` (a scalar breakpoint), step for step (measured 0 apart)."""
    found = heap.solve_transient(A, _switch, t_end=1.0, **RUN)
    given = heap.solve_transient(A, _switch, t_end=1.0, breakpoints=0.5, **RUN)
    expect = Q * 0.5 * (np.array(_switch(0.0)) + np.array(_switch(1.0)))
    np.testing.assert_allclose(_fed(found), expect, rtol=1e-13, atol=0)
    np.testing.assert_allclose(_fed(given), expect, rtol=1e-13, atol=0)
    assert found.diagnostics["steps"] == given.diagnostics["steps"]
    np.testing.assert_allclose(found.phi, given.phi, rtol=0, atol=1e-12)


def test_the_step_does_not_grow_past_a_smooth_feed():
    """A composition swinging by +-0.1 with a 5 s period, over one period: the steps follow
    the feed, so the fed volume is 5 q F to ``feed_tol`` (bound feed_tol t_end max rate /
    fed, about 1e-4 at the default; measured 5.1e-5) and tighter with a smaller feed_tol
    (2.8e-8 at 1e-6)."""
    def swing(t: float) -> list[float]:
        a = 0.1 * math.sin(2 * math.pi * t / 5)
        return [0.2 + a, 0.3, 0.5 - a]

    default = heap.solve_transient(A, swing, t_end=5.0, **RUN)
    tight = heap.solve_transient(A, swing, t_end=5.0, feed_tol=1e-6, **RUN)
    assert np.abs(_fed(default) / (5 * Q * F) - 1).max() < 1e-4
    assert np.abs(_fed(tight) / (5 * Q * F) - 1).max() < 1e-7
    assert tight.diagnostics["steps"] > default.diagnostics["steps"]             # 352 > 56


def test_breakpoints_keep_the_integral_exact_and_the_chute_feeds_nothing():
    """With breakpoints at the pulse's ends the fed volume stays exact (4.0e-15); the chute
    (nothing fed: ``inflow`` None) runs as before."""
    r = heap.solve_transient(A, F, t_end=20.0, rate=_pulse, breakpoints=(10.0, 10.3), **RUN)
    np.testing.assert_allclose(_fed(r), 0.3 * Q * F, rtol=1e-13, atol=0)
    chute = solve_periodic([1.0, 2.0], [0.5, 0.5], Gamma=10.0, cells=16, t_end=0.01,
                           steady_tol=None, progress=False)
    assert chute.diagnostics["fed_volume"] is None and chute.diagnostics["steps"] > 0


# -- 2. the bed's times after a pause --------------------------------------------------------

def _paused(t: float) -> float:
    return 0.0 if 1 <= t < 2 else 1.0


PAUSE = dict(t_end=3.0, rate=_paused, breakpoints=(1, 2, 3), output_every=0.5)


def test_the_controller_dates_every_layer_after_a_pause():
    """rate 1 on [0, 1), 0 on [1, 2), 1 on [2, 3), breakpoints (1, 2, 3), output_every 0.5:
    the controller's layers are 0-0.5, 0.5-1, one empty layer 1-2 (the pause), 2-2.5 and
    2.5-3 (exact)."""
    problem = HeapProblem(A, F, **FIGURE1_HEAP, nx=20, nz=6, rate=_paused)
    settings = MarchSettings(breakpoints=(1, 2, 3), output_every=0.5, progress=False)
    _, report = integrate(LayerTransient(problem, 1e-10), problem.initial_state(None), 3.0,
                          None, settings, NumpyEngine(tol=1e-10), key="")
    assert [(x.start, x.end) for x in report.layers] == [(0, 0.5), (0.5, 1), (1, 2), (2, 2.5),
                                                      (2.5, 3)]
    assert [bool(x.volume.any()) for x in report.layers] == [True, True, False, True, True]
    # what was fed while each layer was laid: half a second of the feed, none in the pause
    fed = np.array([x.fed.sum() for x in report.layers])
    q = FIGURE1_HEAP["q"]
    np.testing.assert_allclose(fed, [0.5 * q, 0.5 * q, 0.0, 0.5 * q, 0.5 * q], rtol=1e-12)


def test_the_bed_is_dated_right_after_a_pause():
    """The issue's reproduction: the bed's times were [0, .5, 1, 2.5, 3] (the 2.0-2.5 s
    layer dated 1.0-2.5)."""
    r = heap.solve_transient(A, F, **PAUSE, **RUN)
    np.testing.assert_allclose(r.bed.time, [0, 0.5, 1, 2, 2.5, 3], rtol=0, atol=1e-12)


# -- 3. a resumed run continues its PVD series -----------------------------------------------

SERIES = dict(diameters=A, feed_fractions=list(F), **FIGURE1_HEAP, t_end=0.4, nx=10, nz=4,
              output_every=0.05, checkpoint_every=3, progress=False)


def _crash_then_resume(tmp_path, monkeypatch, writer):
    """A series run that crashes part-way and is resumed with the series ``writer`` class
    in fed_layer; returns (times listed before the resume, checkpoint time, VTU bytes of the
    frames up to it before the resume, times listed after)."""
    series, ckpt = tmp_path / "run", tmp_path / "run.npz"
    stage = LayerTransient.stage

    def crashing(self, sigma, rhs, guess, t):     # a crash part-way through the run
        if t > 0.31:
            raise KeyboardInterrupt
        return stage(self, sigma, rhs, guess, t)

    with monkeypatch.context() as mp:
        mp.setattr(LayerTransient, "stage", crashing)
        with pytest.raises(KeyboardInterrupt):
            heap.solve_transient(**SERIES, series=series, checkpoint=ckpt)
    before = read_pvd(series.with_suffix(".pvd"))
    t_ckpt = float(np.load(ckpt)["t"])
    kept = {t: f.read_bytes() for t, f in before if t <= t_ckpt}
    monkeypatch.setattr(fed_layer, "SeriesWriter", writer)
    heap.solve_transient(**SERIES, series=series, checkpoint=ckpt, resume=True)
    return before, t_ckpt, kept, read_pvd(series.with_suffix(".pvd"))


def test_a_resumed_series_keeps_its_frames_and_lists_every_time(tmp_path, monkeypatch):
    """With the writer continuing the series (``SeriesWriter(..., resume=True)``, the call
    fed_layer must make when ``resume``), the frames up to the checkpoint stay untouched
    and the index lists every output time 0, 0.05, ..., 0.4 once, in order."""
    before, t_ckpt, kept, after = _crash_then_resume(
        tmp_path, monkeypatch, functools.partial(SeriesWriter, resume=True))
    assert 0 < t_ckpt < 0.4 and len(before) > len(kept) > 1     # frames past the checkpoint
    np.testing.assert_allclose([t for t, _ in after], np.arange(9) * 0.05, rtol=0, atol=1e-12)
    assert len({f.name for _, f in after}) == len(after)
    for t, f in after:
        if t in kept:
            assert f.read_bytes() == kept[t]
        assert f.exists()


def test_a_series_continues_only_an_index_it_can_read(tmp_path):
    """``resume=True`` without an index starts an empty series; an index that is not a PVD
    collection is refused, naming it, rather than silently replaced."""
    fresh = SeriesWriter(tmp_path / "new", resume=True)
    assert fresh.entries == []
    (tmp_path / "bad.pvd").write_text("not xml")
    with pytest.raises(ValueError, match="cannot continue the series .*bad.pvd"):
        SeriesWriter(tmp_path / "bad", resume=True)


def test_a_resumed_heap_run_appends_to_its_series(tmp_path, monkeypatch):
    """The issue's reproduction through the public call: the resumed run rewrote the series
    from its checkpoint on, dropping the earlier frames from the index."""
    *_, after = _crash_then_resume(tmp_path, monkeypatch, SeriesWriter)
    np.testing.assert_allclose([t for t, _ in after], np.arange(9) * 0.05, rtol=0, atol=1e-12)


# -- 4. checkpoints and breakpoints that make no sense ---------------------------------------

CKPT = dict(diameters=A, feed_fractions=list(F), **FIGURE1_HEAP, t_end=0.2, nx=10, nz=4,
            progress=False)


@pytest.mark.parametrize("edit, match", [
    ({"t": -5.0}, "is at t = -5, before the start"),
    ({"t": 0.15}, "not one after another from 0 to t = 0.15"),
    ({"layer_start": 0.05}, "not one after another"),
    ({"dt": 0.0}, "next step dt = 0"),
], ids=["negative", "time-vs-layers", "layers", "step"])
def test_an_edited_checkpoint_is_refused_naming_the_file(tmp_path, edit, match):
    """A checkpoint edited to t = -5 was accepted; now any time that does not fit the
    checkpoint's counters, layers and step is refused, the message naming the file."""
    ckpt = tmp_path / "edited.npz"
    heap.solve_transient(**CKPT, checkpoint=ckpt)
    with np.load(ckpt) as data:
        arrays = {k: data[k] for k in data.files}
    np.savez(ckpt, **{**arrays, **{k: np.array(v) for k, v in edit.items()}})
    with pytest.raises(ValueError, match=match) as err:
        heap.solve_transient(**CKPT, checkpoint=ckpt, resume=True)
    assert str(ckpt) in str(err.value)


def test_a_scalar_breakpoint_is_one_breakpoint_and_others_are_clear_errors():
    """``breakpoints=0.5`` gave "'float' object is not iterable"."""
    assert MarchSettings(breakpoints=0.5).breakpoints == (0.5,)
    assert MarchSettings(breakpoints=np.array([2.0, 1.0])).breakpoints == (1.0, 2.0)
    with pytest.raises(TypeError, match="breakpoints must be a time or a sequence of times"):
        MarchSettings(breakpoints="0.5")


# -- 5. hangs become fast answers or clear errors ---------------------------------------------

def test_a_run_to_1e300_is_a_fast_answer():
    """t_end = 1e300 began with a step of 1e294 and ~480 rejections (measured 497 rejected,
    112 s); the first step now follows the initial rate of change: no rejection, 499 steps
    (the state is steady long before; steps grow x5 each), 1.6 s measured on a quiet
    machine: the step count bounds the work, the wall time depends on the machine's load."""
    r = heap.solve_transient(A, F, t_end=1e300, **RUN)
    assert r.diagnostics["time"] == 1e300 and r.diagnostics["rejected_steps"] == 0
    assert r.diagnostics["steps"] < 600


@pytest.mark.parametrize("options, match", [
    (dict(rtol=1e-12), "rtol = 1e-12 asks for local errors the stages cannot resolve"),
    (dict(atol=1e-12), "atol = 1e-12 asks for local errors the stages cannot resolve"),
    (dict(t_end=1e300, output_every=1.0), "t_end / output_every = 1e.300 / 1"),
    (dict(rate=_pulse, feed_resolution=1e-9), "samples the feed 2e.10 times"),
], ids=["rtol", "atol", "outputs", "feed-samples"])
def test_runs_that_cannot_be_done_are_refused_before_work(options, match):
    """Tolerances below 100 x the stage tolerance (here its floor 1e-10: the estimate would
    measure the stage solves) and more landings or feed samples than the run allows are refused in
    well under a second (measured 0.0 s)."""
    start = time.perf_counter()
    with pytest.raises(ValueError, match=match):
        heap.solve_transient(A, F, **{"t_end": 20.0, **RUN, **options})
    assert time.perf_counter() - start < 2


def test_the_stage_tolerance_follows_the_time_tolerances_and_never_refuses_them():
    """The derived stage tolerance is min(rtol, atol) / 100 within [1e-10, 1e-8] (the
    formula, written out); every rtol or atol it follows is accepted: 100 times a
    hundredth of a value can land an ulp above it (atol = 1.1e-7 and 127 more of these 2001
    values were refused before the check allowed for it)."""
    from fipy_seg.stepping.settings import check_feasible

    def derived(**times):
        settings = MarchSettings(**times)
        return NumpyEngine().stage_tol(settings.rtol, settings.atol)

    assert derived() == 1e-8
    assert derived(rtol=1e-7) == pytest.approx(1e-9, rel=1e-15)
    assert derived(atol=1e-9) == 1e-10                        # the floor
    assert derived(rtol=1.0, atol=1.0) == 1e-8                # the ceiling
    assert NumpyEngine(tol=1e-12).stage_tol(1e-3, 1e-6) == 1e-12      # given, it wins
    assert FipyEngine(sweep_tol=1e-9).stage_tol(1e-3, 1e-3) == 1e-9
    for value in np.geomspace(1e-8, 1e-6, 2001):
        for name in ("rtol", "atol"):
            check_feasible(MarchSettings(**{name: value}), 1.0, NumpyEngine())
    with pytest.raises(ValueError, match="each implicit stage is solved to sweep_tol = 1e-09"):
        check_feasible(MarchSettings(atol=1e-8), 1.0, FipyEngine(sweep_tol=1e-9))


class _Forced:
    """M dy/dt = M (a + b t): a state-independent forcing, its solution y0 + a t + b t^2 / 2
    (closed form). Each stage solve is exact (R + sigma M Y = rhs, solved for Y) and
    records how far the guess it was given lay from its solution."""

    def __init__(self, a: np.ndarray, b: np.ndarray) -> None:
        self.a, self.b, self.mass, self.misses = a, b, np.array([2.0, 0.5]), []

    def residual(self, y, t):
        return -self.mass * (self.a + self.b * t)

    def stage(self, sigma, rhs, guess, t):
        solution = (rhs - self.residual(guess, t)) / (sigma * self.mass)
        self.misses.append(guess - solution)
        return solution

    def outflow(self, y, t):
        return None

    def inflow(self, t):
        return None


def test_each_stage_starts_from_a_prediction_exact_for_a_quadratic_solution():
    """The stage guesses (trbdf2's "Stage guesses") against the closed form y0 + a t + b t^2
    / 2, whose stages TR-BDF2 solves exactly (its trapezoid and BDF2 are exact for a
    quadratic): the first guess (explicit Euler) falls short of the first stage by
    b (gamma dt)^2 / 2 exactly and hits it for b = 0, the second (the quadratic through y_n,
    its slope and the first stage) hits the second stage: measured 1.5e-17 off the first
    miss, the second 2.8e-17 (b = 0: 1.1e-16) of a state of size 0.2 apart (the line through
    y_n and the first stage, used before, missed it by 2.1e-3)."""
    from fipy_seg.stepping.trbdf2 import GAMMA, _step

    y, t, dt = np.array([0.1, 0.2]), 3.0, 0.5
    for b in (np.zeros(2), np.array([0.04, -0.03])):
        system = _Forced(np.array([0.07, 0.11]), b)
        y_new = _step(system, y, system.residual(y, t), t, dt, t, t + dt, MarchSettings())[0]
        exact = y + system.a * dt + b * ((t + dt) ** 2 - t ** 2) / 2
        np.testing.assert_allclose(y_new, exact, rtol=1e-14)
        first, second = system.misses
        np.testing.assert_allclose(first, -b * (GAMMA * dt) ** 2 / 2, rtol=1e-9, atol=1e-15)
        assert np.abs(second).max() < 5e-15 * np.abs(y).max()


def test_a_random_feed_is_refused():
    """A feed returning random fractions each call: the step rejections never ended; now
    the first two calls at t = 0 disagree and the run is refused (0.04 s measured), and a
    feed random only after 5 s is caught where its first "jump" is checked (at 5.2 s)."""
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="the feed is not a function of time: two calls at "
                                         "t = 0 "):
        heap.solve_transient(A, lambda t: rng.dirichlet([1, 1, 1]), t_end=20.0, **RUN)
    with pytest.raises(ValueError, match="the feed is not a function of time"):
        heap.solve_transient(A, lambda t: rng.dirichlet([1, 1, 1]) if t > 5 else F,
                             t_end=20.0, **RUN)


def test_a_streamed_frame_is_measured_against_the_feed_entering_at_its_time(tmp_path):
    """The issue: per-frame segregation indices were against feed(t = 0). Each frame of the
    series written while the run goes measures (1/2) sum_i |c_i - f_i(t)| against the feed
    at its own time: recomputed here from the frame's own c arrays (read back with meshio),
    to 1e-15 (measured 0), and it differs from the index against feed(0) after the switch."""
    import meshio

    def feed(t):
        return [0.6, 0.3, 0.1] if t < 1.0 else [0.1, 0.3, 0.6]

    heap.solve_transient(A, feed, **{**RUN, "nx": 12, "nz": 4}, t_end=2.0,
                         breakpoints=(1.0,), output_every=1.0, series=tmp_path / "s")
    frames = read_pvd(tmp_path / "s.pvd")
    assert [t for t, _ in frames] == [0.0, 1.0, 2.0]
    for t, path in frames:
        data = {k: v[0] for k, v in meshio.read(path).cell_data.items()}
        c = np.array([data[f"c_{d}mm"] for d in (1, 2, 3)])
        expected = 0.5 * np.abs(c - np.array(feed(t))[:, None]).sum(axis=0)
        np.testing.assert_allclose(data["segregation_index"], expected, rtol=0, atol=1e-15)
        if t > 1.0:
            against_start = 0.5 * np.abs(c - np.array(feed(0.0))[:, None]).sum(axis=0)
            assert np.abs(against_start - expected).max() > 0.1


def test_first_stages_that_settle_cost_fewer_newton_steps_and_no_accuracy():
    """A 60 x 12 heap through a composition switch (2 s): with each step's first stage
    allowed to stop within a hundredth of the time tolerances (``settle``, the default)
    against every stage solved to its tolerance (``settle=0``): the same 78 steps, 291
    Newton steps against 323 (measured), each class conserved alike (9.9e-12 both), and the
    two 1.1e-5 apart where both are 7.2e-3 from a run at tolerances 1000 and 100 times
    tighter (the same scheme refined in time): the settled stages' error is 650 times
    below the time error."""
    run = dict(**FIGURE1_HEAP, t_end=2.0, nx=60, nz=12, breakpoints=(0.5,), progress=False)
    switch = functools.partial(_switch_at, 0.5)
    settled = heap.solve_transient(A, switch, **run)
    exact = heap.solve_transient(A, switch, **run, settle=0.0)
    fine = heap.solve_transient(A, switch, **run, rtol=1e-6, atol=1e-8, settle=0.0)
    s, e = settled.diagnostics, exact.diagnostics
    assert s["steps"] == e["steps"] and s["rejected_steps"] == e["rejected_steps"]
    assert s["newton_iterations"] < 0.95 * e["newton_iterations"]            # 291 / 323
    for d in (s, e):
        assert max(map(abs, d["conservation_error"])) < 1e-10                 # 9.9e-12
    apart = np.abs(settled.phi - exact.phi).max()                            # 1.1e-5
    error = np.abs(exact.phi - fine.phi).max()                               # 7.2e-3
    assert apart < 1e-4 and error > 3e-3 and apart < error / 100


def _switch_at(at: float, t: float) -> list[float]:
    return [0.6, 0.3, 0.1] if t < at else [0.1, 0.3, 0.6]
