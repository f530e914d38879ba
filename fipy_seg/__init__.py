"""fipy_seg: size segregation of flowing polydisperse granular mixtures on FiPy.

Implements the continuum model of Schlick et al. (2016, J. Fluid Mech. 797): one transport
equation per size class with the percolation velocity w_p,i = gammadot sum_j S_ij c_j.
The subpackages are the layers of the package, each importing only from those before it
(docs/architecture.md):

1. :mod:`fipy_seg.base`: argument checks, versions, the paper's values, atomic writes;
2. :mod:`fipy_seg.physics`: size distributions, percolation laws, kinematics, mixtures;
3. :mod:`fipy_seg.linalg`: Newton and GMRES;
4. :mod:`fipy_seg.schemes`: the bounded discretisation (chute and fed flowing layer);
5. :mod:`fipy_seg.stepping`: transient settings and the TR-BDF2 stepper;
6. :mod:`fipy_seg.results`: result classes, files, VTU/PVD, pyvista, figures;
7. :mod:`fipy_seg.backends`: the FiPy backend (the only package that imports FiPy);
8. :mod:`fipy_seg.geometries`: chute, bounded heap and cone, and their ``solve_*``;
9. :mod:`fipy_seg.dem`: the LIGGGHTS chute, its profiles and the model against it;
10. :mod:`fipy_seg.apps`: cases, sweeps, benchmarks, the ``fipy-seg`` command.

The geometries and their problems are here too: ``from fipy_seg import heap``;
``p = heap.HeapProblem(A, F, L=..., delta=..., q=..., D=...)``, then
``fipy_seg.solve_steady(p)`` or ``fipy_seg.solve(p, t_end)``.
"""

__version__ = "0.3.0"

from fipy_seg.geometries import chute, cone, heap  # noqa: E402
from fipy_seg.geometries.solve import solve, solve_steady  # noqa: E402
from fipy_seg.linalg.newton import ConvergenceError  # noqa: E402
from fipy_seg.physics.percolation import (  # noqa: E402
    LogRatioLaw,
    PercolationWarning,
    TabulatedLaw,
    s_matrix,
)
from fipy_seg.physics.sizes import (  # noqa: E402
    SizeClasses,
    TabulatedDistribution,
    bin_distribution,
    discrete,
    distribution,
)
from fipy_seg.stepping.engines import FipyEngine, NumpyEngine  # noqa: E402
from fipy_seg.stepping.settings import MarchSettings  # noqa: E402

__all__ = ["ConvergenceError", "LogRatioLaw", "PercolationWarning", "TabulatedLaw", "s_matrix",
           "SizeClasses", "TabulatedDistribution", "bin_distribution", "discrete",
           "distribution", "chute", "cone", "heap", "solve", "solve_steady", "FipyEngine",
           "NumpyEngine", "MarchSettings", "__version__"]
