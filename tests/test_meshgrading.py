"""Graded cell sizes (fipy_seg.schemes.grading): exact properties of the construction (closed
forms: the extent, the first cell, the growth factor, the symmetry; all met to round-off,
measured 2.2e-16 relative at most), and the cell count against its estimate."""

import numpy as np
import pytest

from fipy_seg.schemes.grading import GROWTH, SMALLEST, refined_sizes


@pytest.mark.parametrize("start, end", [(True, False), (True, True), (False, True)])
def test_sizes_fill_the_extent_grow_geometrically_and_never_coarsen(start, end):
    h = 0.5 / 40
    sizes = refined_sizes(0.5, 40, 1e-4, start=start, end=end)
    assert sizes.sum() == pytest.approx(0.5, rel=1e-14, abs=0)         # measured 2.2e-16
    assert sizes.max() <= h * (1 + 1e-12) and sizes.size > 40
    ramp = sizes if start else sizes[::-1]
    assert ramp[0] == pytest.approx(1e-4, rel=1e-14, abs=0)            # measured 0
    np.testing.assert_allclose(ramp[1:10] / ramp[:9], GROWTH, rtol=1e-14)  # measured 1.9e-16
    if start and end:
        np.testing.assert_allclose(sizes, sizes[::-1], rtol=1e-14)    # measured 0
    # a ramp has ln(h / first) / ln(growth) cells and fills about h / (growth - 1), the
    # room of 1 / (growth - 1) bulk cells: measured 0.52 cells off per ramp (a whole cell)
    ends = int(start) + int(end)
    per_end = np.log(h / 1e-4) / np.log(GROWTH) - 1 / (GROWTH - 1)
    assert abs(sizes.size - 40 - ends * per_end) < ends


def test_uniform_when_the_first_cell_is_no_finer_than_the_bulk():
    np.testing.assert_array_equal(refined_sizes(1.0, 10, 0.2), np.full(10, 0.1))
    np.testing.assert_array_equal(refined_sizes(1.0, 10, 1e-3, start=False), np.full(10, 0.1))


def test_first_cell_is_at_least_a_thousandth_of_the_bulk():
    sizes = refined_sizes(1.0, 10, 1e-9)
    assert sizes[0] == pytest.approx(SMALLEST * 0.1, rel=1e-14, abs=0)  # measured 0


def test_few_bulk_cells_halve_the_spacing_until_the_ramps_fit():
    sizes = refined_sizes(1.0, 4, 1e-3, start=True, end=True)
    assert sizes.sum() == pytest.approx(1.0, rel=1e-14, abs=0)         # measured 1.1e-16
    assert sizes.max() <= 1.0 / 8 * (1 + 1e-12)


@pytest.mark.parametrize("args", [(0.0, 10, 1e-3), (1.0, 0, 1e-3), (1.0, 10, -1.0),
                                  (1.0, 10, 1e-3, True, False, 1.0)])
def test_bad_arguments(args):
    with pytest.raises(ValueError, match="refined_sizes needs"):
        refined_sizes(*args)
