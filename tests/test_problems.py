"""The problem objects: validated once, immutable, keyword-only, with a record and a
fingerprint; solving a problem and calling a convenience give the same result."""

import numpy as np
import pytest

import fipy_seg
from fipy_seg import chute, cone, heap
from fipy_seg.base.paper import CONE, FIGURE1_HEAP

A = [1e-3, 2e-3, 3e-3]
F = [0.2, 0.3, 0.5]
GRID = dict(nx=12, nz=4, grading="uniform")


def test_a_problem_cannot_change_once_built():
    p = heap.HeapProblem(A, F, **FIGURE1_HEAP, **GRID)
    with pytest.raises(AttributeError, match="HeapProblem is immutable"):
        p.D = 1e-5
    c = chute.ChuteProblem([1, 2], [0.5, 0.5], Gamma=3.0)
    with pytest.raises(AttributeError, match="ChuteProblem is immutable"):
        c.cells = 8


@pytest.mark.parametrize("call", [
    lambda: heap.solve_steady(A, F, 0.467, 0.01, 5.2e-4, 1.4e-6),
    lambda: cone.solve_transient(A, F, 0.5, 0.03, 0.01, 8.7e-4, 1.4e-6, 1.0),
    lambda: chute.solve_steady([1, 2], [0.5, 0.5], 10.0),
    lambda: chute.solve_periodic([1, 2], [0.5, 0.5], 10.0),
    lambda: heap.HeapProblem(A, F, 0.467, 0.01, 5.2e-4, 1.4e-6),
], ids=["heap steady", "cone transient", "chute steady", "chute periodic", "problem"])
def test_everything_after_the_diameters_and_fractions_is_keyword_only(call):
    """Swapping L and delta passed silently when they were positional."""
    with pytest.raises(TypeError, match="positional argument"):
        call()


def test_a_misspelt_argument_names_both_the_problem_and_the_run_options():
    with pytest.raises(TypeError, match="unknown argument nxx; HeapProblem takes .*nx.*"
                                        "the run takes .*output_every"):
        heap.solve_transient(A, F, **FIGURE1_HEAP, t_end=1.0, nxx=10)


def test_solving_a_problem_is_what_the_conveniences_do():
    """The same numbers to the bit: the conveniences only build the problem."""
    p = heap.HeapProblem(A, F, **FIGURE1_HEAP, **GRID)
    assert np.array_equal(fipy_seg.solve_steady(p).phi,
                          heap.solve_steady(A, F, **FIGURE1_HEAP, **GRID).phi)
    run = fipy_seg.solve(p, 0.5, progress=False)
    assert np.array_equal(run.phi, heap.solve_transient(A, F, **FIGURE1_HEAP, **GRID, t_end=0.5,
                                                        progress=False).phi)
    c = chute.ChuteProblem([1, 2], [0.5, 0.5], Gamma=5.0, cells=16, constraint="flux")
    assert np.array_equal(fipy_seg.solve_steady(c).phi,
                          chute.solve_steady([1, 2], [0.5, 0.5], Gamma=5.0, cells=16,
                                             constraint="flux").phi)
    with pytest.raises(TypeError, match="must be a ChuteProblem, HeapProblem or ConeProblem"):
        fipy_seg.solve_steady({"Gamma": 5.0})


def test_the_record_is_the_problem_and_the_fingerprint_tells_problems_apart():
    """The record holds the inputs and what was resolved from them (never read to decide);
    the fingerprint changes with any input, a feed function's values included (probed at
    PROBE_TIMES), and not with the function object alone."""
    p = cone.ConeProblem(A, F, **CONE, nr=12, nz=4)
    assert p.record["R"] == CONE["R"] and p.record["column_solver"] == "direct"
    assert p.record["first_cell"] == p.first_cell and p.record["nr"] == p.geometry.nx
    base = cone.ConeProblem(A, F, **CONE, nr=12, nz=4).fingerprint()
    assert p.fingerprint() == base
    assert cone.ConeProblem(A, F, **{**CONE, "Q": 9e-4}, nr=12, nz=4).fingerprint() != base

    def switch(at):
        return lambda t: [0.6, 0.3, 0.1] if t < at else [0.1, 0.3, 0.6]

    one = heap.HeapProblem(A, switch(5.0), **FIGURE1_HEAP, **GRID).fingerprint()
    assert heap.HeapProblem(A, switch(5.0), **FIGURE1_HEAP, **GRID).fingerprint() == one
    assert heap.HeapProblem(A, switch(6.0), **FIGURE1_HEAP, **GRID).fingerprint() != one
