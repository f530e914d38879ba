"""The chute with closures of the local flow (ChuteProblem ``segregation=``, ``diffusion=``,
``flow=ChuteFlow(...)``): b(z) and D(z) on the faces, steady and transient, both engines.

References: "closed form" is the bidisperse zero-flux balance
Gamma g b S c (1 - c) = d dc/dz integrated by hand, c = 1 / (1 + K exp(-Gamma S int g b / d)),
with b of the pressure law written out here from its formula (Trewhela et al. 2021 as
docs/model.md states it) and K from the mass constraint by quadrature (independent of the
finite volumes); "plain" is the chute without closures at the same Gamma (the same scheme:
the closures must not change it where they are constant).
"""

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from fipy_seg.geometries.chute import ChuteFlow, ChuteProblem, steady, transient
from fipy_seg.physics.closures import (
    ConstantB,
    ConstantDiffusion,
    ShearDiffusion,
    TrewhelaPressure,
)
from fipy_seg.physics.species import SpeciesMixture

FLOW = ChuteFlow(depth=0.062, shear_rate=31.0, d0=2e-3)     # the paper's chute (seed 3.2)
MIXTURE = ([0.75, 1.0, 1.5], [0.3, 0.4, 0.3])
PRESSURE_LAW = TrewhelaPressure(density=2500.0, inertial_range=None)
# the law's S_ls at p = 0 in units of d0 for 1 and 1.5 (x d0) at 50/50: B dbar F / C with
# dbar = 1.25 and F = (R - 1) + E c_l (R - 1)^2 (docs/model.md), written out
S_LARGE = PRESSURE_LAW.B * 1.25 * (0.5 + PRESSURE_LAW.E * 0.5 * 0.5**2) / PRESSURE_LAW.C


def test_constant_closures_are_the_plain_chute():
    gamma = FLOW.d0 * FLOW.shear_rate * FLOW.depth / 2.2e-5                # 174.7
    plain = steady(ChuteProblem(*MIXTURE, Gamma=gamma, cells=100))
    closed = ChuteProblem(*MIXTURE, segregation=ConstantB(), diffusion=ConstantDiffusion(2.2e-5),
                          flow=FLOW, cells=100)
    assert closed.Gamma == pytest.approx(gamma, rel=1e-14)
    np.testing.assert_allclose(steady(closed).phi, plain.phi, rtol=0, atol=1e-13)   # 2.2e-16


def test_shear_diffusion_on_the_bagnold_profile_is_the_linear_chute():
    """D = C gammadot dbar^2 follows the shear, so g / d = 1 on every face: the steady
    balance is the linear profile's at the same Gamma, up to the quadrature of D_ref."""
    closed = ChuteProblem(*MIXTURE, diffusion=ShearDiffusion(), flow=FLOW, profile="bagnold",
                          cells=100)
    plain = steady(ChuteProblem(*MIXTURE, Gamma=closed.Gamma, cells=100))
    np.testing.assert_allclose(steady(closed).phi, plain.phi, atol=2e-6)  # measured 2.2e-7
    assert closed.record["D_ref_m2_s"] == pytest.approx(
        ShearDiffusion().C * FLOW.shear_rate * (FLOW.d0 * 1.075) ** 2, rel=1e-4)   # dbar


def pressure_profile(gamma: float, s: float, z: np.ndarray) -> np.ndarray:
    """c_large(z) for b(zeta) = 1 / (1 + alpha (-zeta)), alpha = phi rho delta / (C rho* dbar)
    (the pressure law's factor with p = phi rho g cos(theta) delta (-zeta)), mass 1/2."""
    dbar = FLOW.d0 * 0.5 * (1.0 + 1.5)
    alpha = FLOW.solid_fraction * FLOW.density * FLOW.depth / (PRESSURE_LAW.C * 2500.0 * dbar)

    def integral(zz):                                  # int_{-1}^{z} b dzeta
        return -np.log((1 - alpha * zz) / (1 + alpha)) / alpha

    def c(zz, k):
        return 1.0 / (1.0 + k * np.exp(-gamma * s * integral(zz)))

    k = np.exp(brentq(lambda lk: quad(lambda zz: c(zz, np.exp(lk)), -1, 0,
                                      epsabs=1e-14)[0] - 0.5, -200, 200, xtol=1e-14))
    return c(z, k)


def test_a_pressure_law_converges_to_the_closed_form_at_second_order():
    errors = []
    for cells in (100, 200, 400, 800):
        p = ChuteProblem([1.0, 1.5], [0.5, 0.5], segregation=PRESSURE_LAW, Gamma=50.0,
                         flow=FLOW, cells=cells)
        r = steady(p)
        errors.append(np.abs(r.phi[1] - pressure_profile(50.0, S_LARGE, r.z)).max())
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert errors[-1] < 3e-5                                                # 5.9e-6
    # the order approaches 2 as the cells resolve b's steep fall below the surface
    np.testing.assert_allclose(rates, [1.86, 1.93, 1.96], atol=0.05)       # measured
    # the result carries b at its cells: 1 / (1 + alpha (-z)) falls with depth
    assert 0 < r.segregation_factor[0] < r.segregation_factor[-1] < 1       # 0.018, 0.78


def test_variable_d_transient_conserves_mass_and_ends_on_the_steady_profile():
    p = ChuteProblem(*MIXTURE, diffusion=ShearDiffusion(), segregation=PRESSURE_LAW,
                     flow=FLOW, profile="bagnold", cells=64)
    r = transient(p, steady_tol=1e-8, progress=False)
    assert r.diagnostics["mass_error"] < 1e-12                             # 6.7e-16
    np.testing.assert_allclose(r.phi, steady(p).phi, atol=1e-9)            # 7e-11 to 5e-13
    assert r.diffusivity is not None and r.diffusivity.shape == (64,)


@pytest.mark.fipy
def test_fipy_engine_takes_the_chute_closures():
    p = ChuteProblem(*MIXTURE, diffusion=ShearDiffusion(), segregation=PRESSURE_LAW,
                     flow=FLOW, profile="bagnold", cells=48)
    ours = transient(p, t_end=0.05, engine="fipy", progress=False)
    np.testing.assert_allclose(ours.phi, transient(p, t_end=0.05, progress=False).phi,
                               atol=5e-11)                                 # 5.8e-12


@pytest.mark.parametrize("kwargs, error, message", [
    (dict(diffusion=ShearDiffusion()), ValueError, "need flow=ChuteFlow"),
    (dict(segregation=ConstantB(), flow=FLOW, Gamma=0.0), ValueError, "Gamma must be"),
    (dict(flow=FLOW), ValueError, "flow is the state the closures see"),
    (dict(diffusion=ShearDiffusion(), flow=FLOW, Gamma=10.0), ValueError,
     "follows from the closure's D"),
    (dict(segregation=ConstantB(), B=0.3, flow=FLOW), ValueError, "not both"),
    (dict(segregation=ConstantB(), flow=(0.06, 31.0, 2e-3)), TypeError,
     "flow must be a ChuteFlow"),
])
def test_chute_closures_refuse_what_does_not_fit(kwargs, error, message):
    with pytest.raises(error, match=message):
        ChuteProblem(*MIXTURE, **kwargs)


def test_chute_flow_checks_its_units():
    with pytest.raises(ValueError, match=r"depth must be a finite number > 0 \[m\]"):
        ChuteFlow(depth=-1.0, shear_rate=31.0, d0=2e-3)
    with pytest.raises(ValueError, match="angle"):
        ChuteFlow(depth=0.06, shear_rate=31.0, d0=2e-3, angle=95.0)


def test_species_take_a_diffusion_closure_but_no_segregation_closure():
    """Species of two densities with D = C gammadot dbar^2 on the Bagnold profile: g/d = 1 on
    every face, so the linear profile's chute at the same Gamma (as for size classes)."""
    pair = SpeciesMixture([1.0, 1.5], [1.0, 4.0], [0.3, 0.7])
    closed = ChuteProblem(pair, diffusion=ShearDiffusion(), flow=FLOW, profile="bagnold",
                          cells=100)
    plain = steady(ChuteProblem(pair, Gamma=closed.Gamma, cells=100))
    ours = steady(closed)
    np.testing.assert_allclose(ours.phi, plain.phi, atol=2e-6)           # measured 1.4e-7
    assert ours.species_law is not None and ours.diffusivity is not None
    with pytest.raises(ValueError, match="segregation= closures take size classes"):
        ChuteProblem(pair, segregation=ConstantB(), flow=FLOW)


def test_a_diffusion_closure_that_vanishes_inside_the_layer_is_refused():
    """g = 0 over the upper half (a plug riding on a sheared base): D = C gammadot dbar^2
    vanishes there and the steady balance is singular; an error names the closure."""
    from fipy_seg.physics.kinematics import ChuteProfile

    plug = ChuteProfile("plug", lambda z: np.minimum(1.0 + 2.0 * np.asarray(z), 1.0),
                        lambda z: np.where(np.asarray(z) < -0.5, 2.0, 0.0) * np.ones_like(z))
    with pytest.raises(ValueError, match="vanishes inside the layer"):
        ChuteProblem(*MIXTURE, diffusion=ShearDiffusion(), flow=FLOW, profile=plug)
