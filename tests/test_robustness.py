"""Legal inputs that used to fail or hang, each as the issue phrased it."""

import warnings

import numpy as np
import pytest

from fipy_seg import bin_distribution, distribution
from fipy_seg.geometries import chute


def test_a_broad_size_distribution_converges_at_gamma_300():
    """Log-normal sigma 0.8 on 0.2-5 d0 (size ratio 25) in 30 bins, Gamma 300, flux
    constraint: the 18-cell coarsest grid of the sequence cannot resolve its sublayers
    (Newton stalled at a residual of 1e-5 there, ConvergenceError); the sequence now starts
    one grid finer. Checked against the exact invariants of the scheme (sum 1 to round-off,
    measured 4e-16; the flux constraint, measured 1e-16) and 7 s here."""
    classes = bin_distribution(distribution("lognormal", sigma=0.8), 30, a_min=0.2, a_max=5.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")          # far outside the law's fit range, as asked
        r = chute.solve_steady(classes, None, Gamma=300.0, constraint="flux")
    assert r.diagnostics["grids"] == 3 and r.diagnostics["residual"] < 1e-10
    assert r.diagnostics["max_sum_error"] < 1e-14
    assert r.diagnostics["constraint_error"] < 1e-13
    assert np.all(r.phi >= 0)


def test_direct_column_solver_refused_for_many_classes_before_work():
    """Issue: a 50-class heap with method="direct" ran for more than 400 s (O(n^3) band
    factorisations per cell); the problem now refuses it at construction, naming the
    alternative, while 'auto' takes it (as 'krylov') and 'direct' stays open below the
    bound."""
    from fipy_seg.base.paper import FIGURE1_HEAP
    from fipy_seg.geometries.fed_layer import DIRECT_UP_TO
    from fipy_seg.geometries.heap import HeapProblem

    classes = bin_distribution(distribution("lognormal", sigma=0.3), DIRECT_UP_TO + 1,
                               a_min=0.5, a_max=2.0)
    a = classes.diameters * 2e-3
    with pytest.raises(ValueError, match="method='direct' with 31 classes.*method='krylov'"):
        HeapProblem(a, classes.fractions, **FIGURE1_HEAP, method="direct")
    assert HeapProblem(a, classes.fractions, **FIGURE1_HEAP).column_solver == "krylov"
    few = bin_distribution(distribution("lognormal", sigma=0.3), DIRECT_UP_TO,
                           a_min=0.5, a_max=2.0)
    assert HeapProblem(few.diameters * 2e-3, few.fractions, **FIGURE1_HEAP,
                       method="direct").column_solver == "direct"


def test_direct_solver_for_many_classes_of_another_law_warns_before_work():
    """A law without the O(n) Krylov path keeps the direct solver at any size, but above
    DIRECT_UP_TO classes the problem says at construction what that will cost."""
    from fipy_seg.base.paper import FIGURE1_HEAP
    from fipy_seg.geometries.fed_layer import DIRECT_UP_TO
    from fipy_seg.geometries.heap import HeapProblem
    from fipy_seg.physics.percolation import LogRatioLaw, TabulatedLaw, s_matrix

    classes = bin_distribution(distribution("lognormal", sigma=0.3), DIRECT_UP_TO + 1,
                               a_min=0.5, a_max=2.0)
    a = classes.diameters * 2e-3
    table = TabulatedLaw(a, s_matrix(a, LogRatioLaw(0.26)))
    with pytest.warns(RuntimeWarning, match="31 classes with a law other than"):
        problem = HeapProblem(a, classes.fractions, **FIGURE1_HEAP, law=table)
    assert problem.column_solver == "direct"
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        HeapProblem(a, classes.fractions, **FIGURE1_HEAP)          # log law: Krylov, quiet
