"""Streamwise diffusion in the fed layers (``streamwise=True``): the streamwise part of the
seed's div(D grad c) between neighbouring columns, with a constant D.

References: "FiPy" is the FiPy engine, which assembles D on the faces between columns in its
own terms (FiPy's areas, in r for the cone) and solves the whole layer's coupled system at
once, where the numpy engine's Newton steps leave the downstream neighbour out (an
independent solve of the same equations); "steady march" is the repeated column march
(block Gauss-Seidel along the flow), the same discretisation solved another way.
"""

import numpy as np
import pytest

from fipy_seg import cone, heap
from fipy_seg.physics.closures import ShearDiffusion

A, F = [1e-3, 1.5e-3, 2e-3, 3e-3], [0.25] * 4
HEAP = dict(L=0.4, delta=0.012, q=8e-4, D=2e-6)
CONE = dict(R=0.3, r_feed=0.02, delta=0.01, Q=1e-4, D=2e-6)


def test_the_steady_march_and_the_transient_reach_one_state_and_conserve_every_class():
    grid = dict(nx=60, nz=12)
    steady = heap.solve_steady(A, F, **HEAP, **grid, streamwise=True)
    assert steady.parameters["streamwise"] is True
    assert 2 < steady.diagnostics["streamwise_sweeps"] < 60                 # measured 26
    # outflow into the bed = inflow per class, to the columns' Newton tolerance
    assert max(map(abs, steady.diagnostics["mass_balance"])) < 3e-9        # 4.3e-10
    run = heap.solve_transient(A, F, **HEAP, **grid, streamwise=True, t_end=None,
                               steady_tol=1e-7, tol=1e-10, progress=False)
    np.testing.assert_allclose(run.phi, steady.phi, atol=5e-7)              # 5.3e-8
    assert max(map(abs, run.diagnostics["conservation_error"])) < 1e-10    # 1.2e-11
    # the streamwise term moves the layer (most by the end wall, where the flow is slow)
    plain = heap.solve_steady(A, F, **HEAP, **grid)
    moved = np.abs(steady.phi - plain.phi).max(axis=(0, 1))
    assert moved.max() == pytest.approx(2.5e-3, rel=0.2)                    # 2.46e-3
    assert np.argmax(moved) > 0.8 * moved.size


@pytest.mark.fipy
@pytest.mark.parametrize("module, args, grid", [
    (heap, HEAP, dict(nx=20, nz=6)),
    (cone, CONE, dict(nr=20, nz=6)),
])
def test_fipy_solves_the_same_streamwise_equations(module, args, grid):
    run = dict(**args, **grid, grading="uniform", t_end=1.0, progress=False)
    # every numpy stage solved to its tolerance, as FiPy's are (the default lets the first
    # stage of a step stop within a hundredth of the time tolerances: 2e-6 apart)
    ours = module.solve_transient(A, F, **run, streamwise=True, settle=0.0)
    fipy = module.solve_transient(A, F, **run, streamwise=True, engine="fipy")
    plain = module.solve_transient(A, F, **run)
    np.testing.assert_allclose(ours.phi, fipy.phi, atol=3e-9)              # 3e-10
    # the term acts, at 1 s by 5e-5 (heap) and 4e-4 (cone) on these grids: far above the
    # engines' difference
    assert np.abs(ours.phi - plain.phi).max() > 3e-5


@pytest.mark.parametrize("kwargs, message", [
    (dict(diffusion=ShearDiffusion(), D=None), "takes a constant D"),
    (dict(method="krylov"), "takes method='direct'"),
])
def test_streamwise_refuses_what_it_does_not_solve(kwargs, message):
    with pytest.raises(ValueError, match=message):
        heap.HeapProblem(A, F, **{**HEAP, **kwargs}, nx=20, nz=6, streamwise=True)
