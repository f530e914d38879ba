"""fipy_seg: size segregation of flowing polydisperse granular mixtures on FiPy.

Implements the continuum model of Schlick et al. (2016, J. Fluid Mech. 797): one transport
equation per size class with the percolation velocity w_p,i = gammadot sum_j S_ij c_j.

Physics and direct solvers (no FiPy): :mod:`~fipy_seg.percolation`, :mod:`~fipy_seg.sizes`,
:mod:`~fipy_seg.kinematics`, :mod:`~fipy_seg.pairflux`, :mod:`~fipy_seg.steady1d`,
:mod:`~fipy_seg.steady2d`.
Geometries (FiPy): :mod:`~fipy_seg.chute`, :mod:`~fipy_seg.heap`, :mod:`~fipy_seg.cone`
(heap and cone share :mod:`~fipy_seg.layer`).
Output: :mod:`~fipy_seg.output`, :mod:`~fipy_seg.export`, :mod:`~fipy_seg.inspect`,
:mod:`~fipy_seg.plots`; the ``fipy-seg`` command: :mod:`~fipy_seg.cli`.
"""

__version__ = "0.1.0"

from fipy_seg.percolation import LogRatioLaw, TabulatedLaw, s_matrix  # noqa: E402
from fipy_seg.sizes import (  # noqa: E402
    SizeClasses,
    TabulatedDistribution,
    bin_distribution,
    discrete,
    distribution,
)

__all__ = ["LogRatioLaw", "TabulatedLaw", "s_matrix", "SizeClasses", "TabulatedDistribution",
           "bin_distribution", "discrete", "distribution", "__version__"]
