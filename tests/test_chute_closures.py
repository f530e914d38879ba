"""The chute with closures of the local flow (ChuteProblem ``segregation=``, ``diffusion=``,
``flow=ChuteFlow(...)``): b(z) and D(z) on the faces, steady and transient, both engines.

References: "closed form" is the bidisperse zero-flux balance
Gamma g b S c (1 - c) = d dc/dz integrated by hand, c = 1 / (1 + K exp(-Gamma S int g b / d)),
with b of the pressure law written out here from its formula (Trewhela et al. 2021 as
docs/model.md states it) and K from the mass constraint by quadrature (independent of the
finite volumes); "plain" is the chute without closures at the same Gamma (the same scheme:
the closures must not change it where they are constant).
"""

import dataclasses
import json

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
from fipy_seg.results.storage import ResultFileError, load_result, save_result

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
    """D = C gammadot dbar^2 follows the shear, so g / d = 1 on every face (D_ref exact,
    :func:`test_d_ref_is_the_closed_form_layer_mean`): the steady balance is the linear
    profile's at the same Gamma, to round-off."""
    closed = ChuteProblem(*MIXTURE, diffusion=ShearDiffusion(), flow=FLOW, profile="bagnold",
                          cells=100)
    plain = steady(ChuteProblem(*MIXTURE, Gamma=closed.Gamma, cells=100))
    np.testing.assert_allclose(steady(closed).phi, plain.phi, rtol=0,
                               atol=3e-15)                                # measured 2.8e-16


# D = C gammadot dbar^2 at the mixture's mean diameter dbar = d0 sum_i f_i a_i = 1.075 d0
D_SCALE = ShearDiffusion().C * FLOW.shear_rate * (FLOW.d0 * 1.075) ** 2     # [m^2/s]


@pytest.mark.parametrize("profile", ["linear", "bagnold"])
def test_d_ref_is_the_closed_form_layer_mean(profile):
    """D_ref = int_{-1}^0 D dzeta for D = C gammadot_m g(zeta) dbar^2, so
    D_ref = C gammadot_m dbar^2 int_{-1}^0 g dzeta. Linear profile: g = 1. Bagnold profile
    (fipy_seg.physics.kinematics): u/u_s = 1 - (-zeta)^(3/2) and g = du/dzeta =
    (3/2) sqrt(-zeta), so int_{-1}^0 g dzeta = u(0) - u(-1) = 1 (= (3/2)(2/3)): D_ref =
    C gammadot_m dbar^2 for both. The 2000-point midpoint sum this replaced was 1.0e-6 high
    on the Bagnold profile (the square root's singularity at the surface)."""
    p = ChuteProblem(*MIXTURE, diffusion=ShearDiffusion(), flow=FLOW, profile=profile,
                     cells=100)
    # measured 1.3e-15 (linear), 1.6e-15 (bagnold): the rounding of the 64-node sum
    assert p.record["D_ref_m2_s"] == pytest.approx(D_SCALE, rel=1e-14, abs=0)
    assert p.Gamma == pytest.approx(FLOW.d0 * FLOW.shear_rate * FLOW.depth / D_SCALE,
                                    rel=1e-14, abs=0)


def test_a_chute_result_holds_d_in_m2_s_and_writes_d_over_d_ref():
    """Bagnold with D = C gammadot dbar^2: D = D_SCALE g(z) at the cell centres [m^2/s]
    (written out from the profile, g = (3/2) sqrt(-z)), and the VTU array D_over_Dref is
    D/D_ref = g, the only D array of the chute's cell data."""
    p = ChuteProblem(*MIXTURE, diffusion=ShearDiffusion(), flow=FLOW, profile="bagnold",
                     cells=32)
    r = steady(p)
    g = 1.5 * np.sqrt(-r.z)
    np.testing.assert_allclose(r.diffusivity, D_SCALE * g, rtol=2e-15, atol=0)  # 2.2e-16
    data = r.cell_data()
    np.testing.assert_allclose(data["D_over_Dref"], g, rtol=2e-15, atol=0)      # 2.2e-16
    assert "D_m2_s" not in data
    np.testing.assert_allclose(p.diffusion_profile(r.z), g, rtol=2e-15, atol=0)  # 2.2e-16
    with pytest.raises(ValueError, match=r"needs its reference D_ref"):
        dataclasses.replace(r, parameters={k: v for k, v in r.parameters.items()
                                           if k != "D_ref_m2_s"})


def test_a_chute_saved_with_d_over_d_ref_loads_in_m2_s(tmp_path):
    """Files of formats 1-3 held the chute's D/D_ref: loaded, D is in m^2/s (times the
    record's D_ref), and without a D_ref in the record the file is refused by name; a file
    of the current format loads as saved."""
    r = steady(ChuteProblem(*MIXTURE, diffusion=ShearDiffusion(), flow=FLOW,
                            profile="bagnold", cells=32))
    path = save_result(r, tmp_path / "new.npz")
    np.testing.assert_array_equal(load_result(path).diffusivity, r.diffusivity)

    def old_file(name, keep_d_ref=True):
        with np.load(path) as f:
            arrays = dict(f)
        meta = json.loads(str(arrays["meta_json"]))
        meta["format"] = 2
        if not keep_d_ref:
            del meta["parameters"]["D_ref_m2_s"]
        arrays["meta_json"] = np.array(json.dumps(meta))
        arrays["diffusivity"] = r.diffusivity / r.parameters["D_ref_m2_s"]
        np.savez(tmp_path / name, **arrays)
        return tmp_path / name

    np.testing.assert_allclose(load_result(old_file("old.npz")).diffusivity, r.diffusivity,
                               rtol=2e-15, atol=0)                        # measured 2.2e-16
    with pytest.raises(ResultFileError,
                       match=r"format 2 holds its diffusivity as D/D_ref.*D_ref_m2_s"):
        load_result(old_file("old_no_ref.npz", keep_d_ref=False))


@pytest.mark.parametrize("profile", ["linear", "bagnold"])
def test_closures_take_one_point(profile):
    """ChuteProblem.shear and the D/D_ref profile at one z (a scalar, a 1-point array, the
    base and the surface included) are their values at that z among many (the built-in
    closures read no shear-rate gradient, the one field a lone point takes from a
    partner), of z's shape; ChuteFlow.state of a scalar is a state of shape ()."""
    p = ChuteProblem(*MIXTURE, diffusion=ShearDiffusion(), segregation=PRESSURE_LAW,
                     flow=FLOW, profile=profile, cells=16)
    z = np.array([-1.0, -0.7, -0.3, 0.0])
    many_g, many_d = p.shear(z), p.diffusion_profile(z)
    for k, zk in enumerate(z):
        for one in (zk, np.array([zk])):
            g, d = p.shear(one), p.diffusion_profile(one)
            assert np.shape(g) == np.shape(d) == np.shape(one)
            np.testing.assert_allclose(g, many_g[k], rtol=1e-15, atol=0)   # measured 0
            np.testing.assert_allclose(d, many_d[k], rtol=1e-15, atol=0)   # measured 0
    assert FLOW.state(-0.5, p.profile, FLOW.d0).shape == ()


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
    r = transient(p, steady_tol=1e-8, tol=1e-10, progress=False)         # stages as steady's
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
    np.testing.assert_allclose(ours.phi, plain.phi, rtol=0, atol=7e-15)  # measured 6.7e-16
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
