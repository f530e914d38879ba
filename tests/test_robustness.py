"""Legal inputs that used to fail or hang, each as the issue phrased it."""

import warnings

import numpy as np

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
