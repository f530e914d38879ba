"""Accuracy of the default grids against 4x finer cells (fipy_seg.apps.accuracy; the same
scheme refined, its grading included): the issue's target of a deposit error at most 0.01
for every class at every x, the feed zone included. The 3-class cases run in the fast tier
(tests/test_heap.py, tests/test_cone.py); the binned ones here."""

import numpy as np
import pytest

from fipy_seg.apps import accuracy


@pytest.mark.slow
@pytest.mark.parametrize("case, near, away", [("heap-50", 3.2e-4, 6.6e-4),
                                              ("cone-20", 8.8e-4, 2.7e-3)])
def test_binned_cases_meet_the_target(case, near, away):
    """Measured errors near the feed and away (stated; measured again 3.2e-4 / 6.6e-4 and
    8.8e-4 / 2.7e-3), within a factor 3 either way; order away measured 1.92 and 1.86."""
    s = accuracy.study(case)
    assert near / 3 < s.error_near < near * 3, s
    assert away / 3 < s.error_away < away * 3, s
    assert s.order_away > 1.6, s


def test_restriction_averages_split_columns_by_base_area():
    """A deposit equal to 1/r on a cone's columns split in 2, averaged back by the base area
    r dr, is int dr / int r dr = 2 / (r0 + r1) over each coarse column (closed form, exact
    for the cells' r_centre dr measure)."""
    from fipy_seg import cone
    from fipy_seg.base.paper import CONE

    coarse = cone.solve_steady([1e-3, 2e-3], [0.5, 0.5], **CONE, nr=20, nz=5, B=0.0,
                               grading="uniform")
    fine = cone.solve_steady([1e-3, 2e-3], [0.5, 0.5], **CONE, **accuracy.split_grid(coarse, 2),
                             B=0.0)
    assert fine.grid.shape == (10, 40)
    fine.phi[0, 0, :] = 1.0 / fine.grid.along
    r0, r1 = coarse.grid.edges[0][:-1], coarse.grid.edges[0][1:]
    np.testing.assert_allclose(accuracy.restrict(fine, 2)[0], 2 / (r0 + r1),
                               rtol=1e-14)                                  # measured 4e-16
