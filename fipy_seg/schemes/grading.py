"""Graded cell sizes: a uniform bulk spacing refined geometrically towards a boundary.

A fed layer has thin sublayers where the flow enters and where it meets the base and the
free surface: there the percolation flux and the diffusion balance over a length
l = D / w_p, much shorter than the layer (docs/numerics.md, "Graded grids"). The sizes here
start at a first cell of about l at each refined end and grow by a fixed ratio until they
reach the bulk spacing, which they keep elsewhere; the bulk spacing is the one a uniform
grid of ``cells`` cells would have, so a graded grid is never coarser than the uniform one.

Plain numpy.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

GROWTH = 1.2
"""Ratio of neighbouring cell sizes in the refined zones. Near 1 the scheme keeps its second
order on the graded grid (the truncation error of a smoothly stretched grid has a term in
(ratio - 1) h); 1.2 adds few cells: about ln(h / first) / ln(1.2) per refined end."""


SMALLEST = 1e-3
"""No refined cell is smaller than this fraction of the bulk spacing. Finer ends would cost
ln(1000) / ln(1.2) = 38 more cells each, and columns a hundred thousand times thinner than
their height carry round-off of the same order into the sum of the classes (measured 1e-8
at D = 1e-9 on the cone); the sublayer is then partly unresolved, which the bounded scheme
tolerates (it stays in [0, 1])."""


def refined_sizes(extent: float, cells: int, first: float, start: bool = True,
                  end: bool = False, growth: float = GROWTH) -> NDArray:
    """Cell sizes over ``extent`` [m]: the bulk spacing h = extent / cells, refined towards
    the start and/or the end from a first cell of size ``first`` [m] growing by ``growth``.

    ``first`` is raised to :data:`SMALLEST` h if smaller. Returns ``cells`` equal sizes
    when ``first >= h`` or neither end is refined; otherwise
    more cells than ``cells``, none larger than h, adding up to ``extent`` exactly (with so
    few cells that the refined ends would not fit, the bulk spacing is halved until they
    do).
    """
    if not (extent > 0 and cells >= 1 and first > 0 and growth > 1):
        raise ValueError(f"refined_sizes needs extent > 0, cells >= 1, first > 0 and "
                         f"growth > 1, got {extent}, {cells}, {first}, {growth}")
    h = extent / cells
    first = max(first, SMALLEST * h)
    if first >= h or not (start or end):
        return np.full(cells, h)
    ramp = first * growth ** np.arange(int(np.ceil(np.log(h / first) / np.log(growth))))
    ramp = ramp[ramp < h]
    ends = int(start) + int(end)
    rest = extent - ends * ramp.sum()
    if rest <= 0:           # so few bulk cells that the ramps overfill: halve the spacing
        return refined_sizes(extent, 2 * cells, first, start, end, growth)
    k = max(int(np.ceil(rest / h - 1e-9)), 1)
    bulk = np.full(k, rest / k)
    parts = ([ramp] if start else []) + [bulk] + ([ramp[::-1]] if end else [])
    return np.concatenate(parts)
