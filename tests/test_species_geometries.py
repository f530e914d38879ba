"""Mixtures of species (size and density) in the geometries: the concentration-dependent pair
flux (fipy_seg.schemes.pairflux.ConcentrationPairFlux), the chute, the heap and the cone.

References: "ODE" is the bidisperse chute's zero-flux balance dc/dz = Gamma a_s c (1 - c)
(A + B (1 - c)) integrated here with scipy (independent of the finite-volume scheme);
"closed form" is Duan et al.'s (2021) no-segregation concentration
(fipy_seg.physics.species.no_segregation_concentration, tested against the paper's
formula in tests/test_species.py); "FD" is a central finite difference of the scheme's own
flux (same scheme); "size-only" is the package's size model on the same grid (eq. 2.3).
"""

import warnings

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from fipy_seg.geometries.chute import ChuteProblem, steady, transient
from fipy_seg.geometries.cone import ConeProblem
from fipy_seg.geometries.fed_layer import solve_layer_steady, solve_layer_transient
from fipy_seg.geometries.heap import HeapProblem
from fipy_seg.physics.species import (
    LogRatioSuperposition,
    SizeDensityLaw,
    SpeciesMixture,
    duan2021_coefficients,
    no_segregation_concentration,
)
from fipy_seg.schemes.pairflux import (
    ConcentrationPairFlux,
    PairFlux,
    SharedWeightConcentrationFlux,
)

# large-heavy over small-light, inside Duan et al.'s fitted range (R_d 1.5, R_rho 4)
SIZE_RATIO, DENSITY_RATIO = 1.5, 4.0
C_EQ = float(no_segregation_concentration(SIZE_RATIO, DENSITY_RATIO))     # 0.49490
HEAP = dict(L=0.4, delta=0.012, q=8e-4, D=1e-6, nx=60, nz=20)


def pair(f_large: float) -> SpeciesMixture:
    """Small light (1 mm, 1000 kg/m^3) and large heavy (1.5 mm, 4000 kg/m^3) grains."""
    return SpeciesMixture([1e-3, SIZE_RATIO * 1e-3], [1000.0, 1000.0 * DENSITY_RATIO],
                          [1.0 - f_large, f_large])


def chute_pair(f_large: float) -> SpeciesMixture:
    """The same pair in units of d0 = the small diameter (the chute's unit)."""
    return SpeciesMixture([1.0, SIZE_RATIO], [1.0, DENSITY_RATIO], [1.0 - f_large, f_large])


# -- the pair flux -----------------------------------------------------------------------

def test_pair_flux_is_antisymmetric_and_its_jacobian_exact():
    law = SizeDensityLaw([1.0, 1.5, 1.5, 2.0], [2500, 2500, 6000, 1000], warn=False)
    rng = np.random.default_rng(1)
    faces = 7
    shear, h = rng.uniform(0.5, 2.0, faces), np.full(faces, 0.1)
    flux = ConcentrationPairFlux(law, shear, h, 0.05)
    lower, upper = rng.dirichlet(np.ones(4), faces).T, rng.dirichlet(np.ones(4), faces).T
    assert np.abs(flux.flux(lower, upper).sum(axis=0)).max() < 1e-15      # 2.8e-17
    d_lower, d_upper = flux.jacobian(lower, upper)
    eps = 1e-7
    for k in range(4):
        e = np.zeros_like(lower)
        e[k] = eps
        fd_lower = (flux.flux(lower + e, upper) - flux.flux(lower - e, upper)) / (2 * eps)
        fd_upper = (flux.flux(lower, upper + e) - flux.flux(lower, upper - e)) / (2 * eps)
        np.testing.assert_allclose(d_lower[:, k], fd_lower, atol=2e-9)    # FD: 1.9e-10
        np.testing.assert_allclose(d_upper[:, k], fd_upper, atol=2e-9)    # FD: 2.1e-10
    jvp = flux.linearize(lower, upper)[0]
    a, b = rng.normal(size=lower.shape), rng.normal(size=lower.shape)
    np.testing.assert_allclose(jvp(a, b), np.einsum("ikf,kf->if", d_lower, a)
                               + np.einsum("ikf,kf->if", d_upper, b), atol=1e-14)


def test_pair_flux_of_a_constant_law_is_pair_flux():
    """s1 = 0 (LogRatioSuperposition at equal densities is eq. 2.3): the same numbers."""
    law = SizeDensityLaw([1.0, 2.0, 3.0], 2500.0, LogRatioSuperposition(), warn=False)
    rng = np.random.default_rng(2)
    shear, h = rng.uniform(0.5, 2.0, 5), np.full(5, 0.1)
    lower, upper = rng.dirichlet(np.ones(3), 5).T, rng.dirichlet(np.ones(3), 5).T
    ours = ConcentrationPairFlux(law, shear, h, 0.05).flux(lower, upper)
    theirs = PairFlux(law.s_parts[0], shear, h, 0.05).flux(lower, upper)
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-15)


def pair_by_pair(law, shear, w, lower, upper):
    """G_ij = m+ P_ij(w) + m- P_ij(1 - w) with m = gammadot S_ij(mean face c), summed over j,
    written pair by pair (docs/density.md), one weight per face."""
    s0, s1 = law.s_parts
    n, faces = lower.shape
    flux = np.zeros((n, faces))
    for f in range(faces):
        mean = 0.5 * (lower[:, f] + upper[:, f])
        for i in range(n):
            for j in range(n):
                m = shear[f] * (s0[i, j] + s1[i, j] * mean[law.small[i, j]])
                a = w[f] if m > 0 else 1.0 - w[f]
                flux[i, f] += m * ((a * lower[i, f] + (1 - a) * upper[i, f])
                                   * ((1 - a) * lower[j, f] + a * upper[j, f]))
    return flux


def test_shared_weight_flux_is_the_pair_formula_with_an_exact_jacobian():
    law = SizeDensityLaw([1.0, 1.5, 1.5, 2.0], [2500, 2500, 6000, 1000], warn=False)
    rng = np.random.default_rng(3)
    faces = 6
    shear, w = rng.uniform(0.5, 2.0, faces), rng.uniform(0.5, 1.0, faces)
    flux = SharedWeightConcentrationFlux(law, shear, w)
    lower, upper = rng.dirichlet(np.ones(4), faces).T, rng.dirichlet(np.ones(4), faces).T
    np.testing.assert_allclose(flux.flux(lower, upper),
                               pair_by_pair(law, shear, w, lower, upper), atol=1e-15)
    d_lower, d_upper = flux.jacobian(lower, upper)
    eps = 1e-7
    for k in range(4):
        e = np.zeros_like(lower)
        e[k] = eps
        np.testing.assert_allclose(
            d_lower[:, k], (flux.flux(lower + e, upper) - flux.flux(lower - e, upper)) / (2 * eps),
            atol=2e-9)                                                       # FD: ~1e-10
        np.testing.assert_allclose(
            d_upper[:, k], (flux.flux(lower, upper + e) - flux.flux(lower, upper - e)) / (2 * eps),
            atol=2e-9)
    a, b = rng.normal(size=lower.shape), rng.normal(size=lower.shape)
    np.testing.assert_allclose(flux.linearize(lower, upper)[0](a, b),
                               np.einsum("ikf,kf->if", d_lower, a)
                               + np.einsum("ikf,kf->if", d_upper, b), atol=1e-14)
    part = flux.take((slice(2, 5),))
    np.testing.assert_allclose(part.flux(lower[:, 2:5], upper[:, 2:5]),
                               flux.flux(lower, upper)[:, 2:5], rtol=0, atol=0)
    # the cached coefficients are read-only: a caller cannot change later fluxes through them
    a_lower, _ = flux.coefficients(lower, upper)
    with pytest.raises(ValueError, match="read-only"):
        a_lower *= 0.0


# -- the chute ---------------------------------------------------------------------------

def ode_profile(f_large: float, gamma: float, z: np.ndarray) -> np.ndarray:
    """c_large(z) of the bidisperse chute (linear profile, g = 1) with mass f_large: the
    zero-flux balance dc/dz = Gamma a_s c (1 - c) (A + B (1 - c)) shot from the base."""
    a, b = duan2021_coefficients(SIZE_RATIO, DENSITY_RATIO)

    def rhs(_, c):
        return gamma * 1.0 * c * (1 - c) * (a + b * (1 - c))

    def profile(c0):
        sol = solve_ivp(rhs, (-1.0, 0.0), [c0], dense_output=True, rtol=1e-12, atol=1e-14)
        return sol.sol

    def mass(c0):
        zz = np.linspace(-1, 0, 4001)
        return np.trapezoid(profile(c0)(zz)[0], zz) - f_large

    c0 = brentq(mass, 1e-9, 1 - 1e-9, xtol=1e-14)
    return profile(c0)(z)[0]


def test_chute_converges_to_the_ode_at_second_order():
    errors = []
    for cells in (50, 100, 200):
        r = steady(ChuteProblem(chute_pair(0.7), Gamma=20.0, cells=cells))
        errors.append(np.abs(r.phi[1] - ode_profile(0.7, 20.0, r.z)).max())
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert errors[-1] < 2e-4                      # ODE: 3.0e-5 at 200 cells
    np.testing.assert_allclose(rates, 2.0, atol=0.15)                     # 2.00, 2.00


@pytest.mark.parametrize("f_large, where", [(0.3, "bottom"), (0.7, "top")])
def test_chute_at_strong_segregation_leaves_the_no_segregation_mixture(f_large, where):
    """Below c_eq the large heavy grains sink, above it they rise (Duan et al. 2021); at
    Gamma = 500 the sublayer they leave holds the mixture that does not segregate."""
    r = steady(ChuteProblem(chute_pair(f_large), Gamma=500.0))
    base, surface = r.phi[1, 0], r.phi[1, -1]
    if where == "bottom":
        assert base == pytest.approx(C_EQ, abs=1e-6) and surface < 1e-6   # 0.494899, 2e-13
    else:
        assert surface > 1 - 1e-6 and base == pytest.approx(C_EQ, abs=1e-6)
    assert r.phi.min() >= -1e-12 and r.phi.max() <= 1 + 1e-12             # bounded
    assert r.diagnostics["max_sum_error"] < 1e-14                          # 2.2e-16
    assert r.diagnostics["constraint_error"] < 1e-12


def test_chute_transient_conserves_each_species_and_reaches_the_steady_profile():
    p = ChuteProblem(chute_pair(0.7), Gamma=10.0, cells=64)
    r = transient(p, steady_tol=1e-9, tol=1e-10, progress=False)
    assert r.diagnostics["mass_error"] < 1e-12
    np.testing.assert_allclose(r.phi, steady(p).phi, atol=5e-8)           # 4.1e-9


def test_chute_species_with_equal_densities_are_the_size_model():
    mix = SpeciesMixture([1.0, 2.0, 3.0], 2500.0, [0.3, 0.4, 0.3])
    law = SizeDensityLaw.from_mixture(mix, LogRatioSuperposition())
    ours = steady(ChuteProblem(mix, Gamma=30.0, law=law, cells=96))
    theirs = steady(ChuteProblem([1.0, 2.0, 3.0], [0.3, 0.4, 0.3], Gamma=30.0, cells=96))
    np.testing.assert_allclose(ours.phi, theirs.phi, rtol=0, atol=1e-12)


# -- the heap and the cone ---------------------------------------------------------------

def deposit_index(result) -> float:
    """Largest segregation index of the deposit along the layer against the feed."""
    return float(0.5 * np.abs(result.deposit - result.classes.fractions[:, None])
                 .sum(axis=0).max())


def test_heap_on_the_no_segregation_line_stays_mixed():
    on = deposit_index(solve_layer_steady(HeapProblem(pair(C_EQ), **HEAP)))
    below = deposit_index(solve_layer_steady(HeapProblem(pair(0.35), **HEAP)))
    above = deposit_index(solve_layer_steady(HeapProblem(pair(0.65), **HEAP)))
    assert on < 1e-12           # the target is 0.02; S = 0 at c_eq, so 0.0 exactly
    assert below > 0.2 and above > 0.2                                     # 0.314, 0.321


def test_heap_species_with_equal_densities_are_the_size_model():
    mix = SpeciesMixture([1e-3, 2e-3], 2500.0, [0.5, 0.5])
    law = SizeDensityLaw.from_mixture(mix, LogRatioSuperposition())
    ours = solve_layer_steady(HeapProblem(mix, law=law, **HEAP))
    theirs = solve_layer_steady(HeapProblem([1e-3, 2e-3], [0.5, 0.5], **HEAP))
    np.testing.assert_allclose(ours.phi, theirs.phi, rtol=0, atol=1e-12)


def test_heap_transient_of_species_reaches_the_steady_march():
    mix = SpeciesMixture([1e-3, 1.5e-3, 1.5e-3], [2500.0, 2500.0, 6000.0], [0.4, 0.3, 0.3])
    p = HeapProblem(mix, L=0.4, delta=0.012, q=8e-4, D=2e-6, nx=40, nz=16)
    r = solve_layer_transient(p, None, 1e-6, progress=False)
    np.testing.assert_allclose(r.phi, solve_layer_steady(p).phi, atol=2e-5)   # 1.8e-6
    assert r.diagnostics["max_sum_error"] < 1e-12


def test_cone_of_species_is_bounded_and_sums_to_one():
    mix = SpeciesMixture([1e-3, 1.5e-3, 1.5e-3], [2500.0, 2500.0, 6000.0], [0.4, 0.3, 0.3])
    r = solve_layer_steady(ConeProblem(mix, R=0.3, r_feed=0.02, delta=0.01, Q=1e-4, D=2e-6,
                                       nr=40, nz=16))
    assert r.diagnostics["max_sum_error"] < 1e-12                         # 2.9e-13
    assert r.phi.min() > -1e-12 and r.phi.max() < 1 + 1e-12


# -- bad input -----------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, message", [
    (dict(B=0.3), "B is the prefactor of the size-only law"),
    (dict(law=SizeDensityLaw([1.0, 2.0], [1.0, 1.0], warn=False)),
     "law must be built on the mixture's species"),
    (dict(law=lambda a, b: a - b), "law must be a SizeDensityLaw"),
])
def test_chute_refuses_what_does_not_apply_to_species(kwargs, message):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises((TypeError, ValueError), match=message):
            ChuteProblem(chute_pair(0.5), **kwargs)


@pytest.mark.fipy
def test_fipy_engine_solves_the_numpy_engines_equations_for_species():
    """The same discretisation on FiPy's terms (the Newton linearisation of a flux with a
    cubic part: J(c*) - dJ(c*) c* as the explicit source)."""
    p = ChuteProblem(chute_pair(0.7), Gamma=10.0, cells=64)
    ours = transient(p, t_end=0.5, engine="fipy", progress=False)
    np.testing.assert_allclose(ours.phi, transient(p, t_end=0.5, progress=False).phi,
                               atol=5e-11)                                # 4.8e-12
    assert ours.diagnostics["mass_error"] < 1e-12                         # 1.4e-14


@pytest.mark.fipy
@pytest.mark.slow
def test_fipy_engine_heap_of_species_matches_numpy():
    mix = SpeciesMixture([1e-3, 1.5e-3, 1.5e-3], [2500.0, 2500.0, 6000.0], [0.4, 0.3, 0.3])
    p = HeapProblem(mix, L=0.4, delta=0.012, q=8e-4, D=2e-6, nx=30, nz=12)
    ours = solve_layer_transient(p, 2.0, engine="fipy", progress=False)
    # every numpy stage to its tolerance, as FiPy's (settle=0: the first stages may stop
    # within a hundredth of the time tolerances otherwise)
    numpy = solve_layer_transient(p, 2.0, progress=False, settle=0.0)
    np.testing.assert_allclose(ours.phi, numpy.phi, atol=1e-9)            # 8.1e-11


def test_heap_checkpoints_tell_species_of_other_densities_apart():
    light, heavy = pair(0.5), SpeciesMixture([1e-3, 1.5e-3], [1000.0, 1500.0], [0.5, 0.5])
    assert (HeapProblem(light, **HEAP).fingerprint()
            != HeapProblem(heavy, **HEAP).fingerprint())
    assert "(0.0015, 4000)" in HeapProblem(light, **HEAP).record["law"]


def test_heap_refuses_fractions_beside_a_species_mixture():
    with pytest.raises(ValueError, match="feed_fractions must be None"):
        HeapProblem(pair(0.5), [0.3, 0.7], **HEAP)


def test_heap_refuses_a_segregation_closure_for_species():
    from fipy_seg.physics.closures import ConstantB

    with pytest.raises(ValueError, match="SpeciesMixture's segregation is its SizeDensityLaw"):
        HeapProblem(pair(0.5), segregation=ConstantB(), **HEAP)
