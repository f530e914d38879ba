import warnings

import pytest

from fipy_seg.physics.percolation import PercolationWarning


@pytest.fixture(autouse=True)
def _quiet_percolation_warnings():
    """Size-ratio warnings are tested explicitly; elsewhere they are expected noise."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PercolationWarning)
        yield


def observed_order(cells, errors):
    """Least-squares slope of log(error) against log(1/cells)."""
    import numpy as np

    return float(-np.polyfit(np.log(cells), np.log(errors), 1)[0])
