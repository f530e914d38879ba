"""Closures (fipy_seg.physics.closures): the local state, D(state, c) and S(state[, c]).

References are named in each test: "hand" is an independent scalar evaluation of the
published formula with ``math`` (not the module's code), "LogRatioLaw" the paper's eq. 2.3
in fipy_seg.physics.percolation. Tolerances sit within about 10x of the measured error,
which is written beside them.
"""

import math
import subprocess
import sys
import warnings

import numpy as np
import pytest

from fipy_seg.physics.closures import (
    Closures,
    ConstantB,
    ConstantDiffusion,
    JingInertial,
    LocalState,
    ShearDiffusion,
    SizeLaw,
    TabulatedB,
    TrewhelaPressure,
    as_diffusion,
    as_segregation,
    percolation_velocities,
)
from fipy_seg.physics.percolation import LogRatioLaw, PercolationWarning, TabulatedLaw, s_matrix

RHO, PHI, ANGLE, G = 2500.0, 0.6, 25.0, 9.81
GN = G * math.cos(math.radians(ANGLE))


def heap_column(nz=21, delta=0.01, k=2.3, gamma_s=40.0, d=2e-3):
    """A column of the heap's exponential layer, z from -delta to the surface at 0."""
    z = np.linspace(-delta, 0.0, nz)
    gd = gamma_s * np.exp(k * z / delta)
    state = LocalState.lithostatic(z, 0.0, gd, density=RHO, solid_fraction=PHI, angle=ANGLE,
                                   mean_diameter=d)
    return z, gd, state


# ---------------------------------------------------------------------------------------------
# LocalState


def test_lithostatic_state_against_hand_values():
    z, gd, st = heap_column()
    for m in (0, 7, 13):
        depth = -z[m]
        p = PHI * RHO * G * math.cos(math.radians(ANGLE)) * depth          # hand
        assert st.pressure[m] == pytest.approx(p, rel=1e-15)               # measured 0
        inertial = gd[m] * 2e-3 / math.sqrt(p / RHO)
        assert st.inertial_number[m] == pytest.approx(inertial, rel=1e-15)  # measured 0
    assert st.pressure[-1] == 0.0
    np.testing.assert_array_equal(st.pressure_gradient, -PHI * RHO * GN)
    assert st.gravity == pytest.approx(GN, rel=1e-15) and st.density == RHO


def test_surface_is_regularised_half_a_diameter_down():
    """At z = h the continuum pressure is 0; I uses p_s = phi rho g cos(theta) d / 2 (hand)."""
    z, gd, st = heap_column()
    p_s = 0.5 * PHI * RHO * GN * 2e-3
    assert st.surface_pressure[-1] == pytest.approx(p_s, rel=1e-15)      # measured 0
    assert st.regularised_pressure[-1] == pytest.approx(p_s, rel=1e-15)
    assert st.inertial_number[-1] == pytest.approx(gd[-1] * 2e-3 / math.sqrt(p_s / RHO),
                                                   rel=1e-15)       # measured 0
    # below the first half diameter the floor is inactive
    assert st.regularised_pressure[0] == st.pressure[0]


def test_shear_rate_gradient_matches_numpy_and_the_exact_derivative():
    z, gd, st = heap_column(nz=41)
    # same formula as numpy.gradient (measured 2.7e-15 relative, round-off)
    np.testing.assert_allclose(st.shear_rate_gradient, np.gradient(gd, z), rtol=3e-14)
    exact = 2.3 / 0.01 * gd
    interior = slice(1, -1)
    # second order inside: measured 5.5e-4 relative with 40 cells
    np.testing.assert_allclose(st.shear_rate_gradient[interior], exact[interior], rtol=5e-3)


def test_two_dimensional_state_with_a_surface_per_column():
    """A heap's (nx, nz) field with z given per point and a surface that slopes."""
    x = np.linspace(0.0, 1.0, 4)[:, None]
    surface = 0.1 * x                                     # (4, 1)
    zeta = np.linspace(-1.0, 0.0, 6)[None, :]
    z = surface + 0.01 * zeta                             # (4, 6)
    gd = 30.0 * np.exp(2.3 * zeta) * (1.0 - 0.5 * x)
    st = LocalState.lithostatic(z, surface, gd, density=RHO, solid_fraction=PHI, angle=ANGLE,
                                mean_diameter=2e-3, axis=1)
    assert st.shape == (4, 6)
    np.testing.assert_allclose(st.pressure[:, 0], PHI * RHO * GN * 0.01, rtol=7e-15)  # 6.7e-16
    for row in range(4):   # row by row as numpy.gradient (measured 4.4e-16)
        np.testing.assert_allclose(st.shear_rate_gradient[row], np.gradient(gd[row], z[row]),
                                   rtol=5e-15)
    # 1-D z along the axis gives the same state
    st1 = LocalState.lithostatic(z[0], surface[0, 0], gd[:1], density=RHO, solid_fraction=PHI,
                                 angle=ANGLE, mean_diameter=2e-3, axis=1)
    np.testing.assert_allclose(st1.pressure[0], st.pressure[0], rtol=1e-15)   # measured 0


def test_lithostatic_refuses_bad_input():
    z = np.linspace(-0.01, 0.0, 5)
    gd = np.ones(5)
    kw = dict(density=RHO, solid_fraction=PHI, angle=ANGLE, mean_diameter=2e-3)
    with pytest.raises(ValueError, match="above the free surface"):
        LocalState.lithostatic(z, -0.005, gd, **kw)
    with pytest.raises(ValueError, match="monotonic"):
        LocalState.lithostatic(z[[0, 2, 1, 3, 4]], 0.0, gd, **kw)
    with pytest.raises(ValueError, match="solid_fraction"):
        LocalState.lithostatic(z, 0.0, gd, **{**kw, "solid_fraction": 1.2})
    with pytest.raises(ValueError, match="angle"):
        LocalState.lithostatic(z, 0.0, gd, **{**kw, "angle": 90.0})
    with pytest.raises(ValueError, match="mean_diameter"):
        LocalState.lithostatic(z, 0.0, gd, **{**kw, "mean_diameter": 0.0})
    with pytest.raises(ValueError, match=">= 0"):
        LocalState.lithostatic(z, 0.0, -gd, **kw)
    with pytest.raises(ValueError, match="at least 2 points"):
        LocalState.lithostatic(z[:1], 0.0, gd[:1], **kw)
    with pytest.raises(TypeError, match="density"):
        LocalState.lithostatic(z, 0.0, gd, **{**kw, "density": "glass"})


def test_local_state_fields_are_checked_and_read_only():
    st = LocalState(shear_rate=[1.0, 2.0], pressure=5.0)
    assert st.shape == (2,) and st.pressure.shape == (2,)
    with pytest.raises(ValueError):
        st.pressure[0] = 1.0
    with pytest.raises(ValueError, match="broadcast"):
        LocalState(shear_rate=[1.0, 2.0], pressure=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="pressure must be >= 0"):
        LocalState(shear_rate=[1.0], pressure=[-1.0])
    with pytest.raises(ValueError, match="finite"):
        LocalState(shear_rate=[np.inf])
    with pytest.raises(ValueError, match="needs the local gravity"):
        TrewhelaPressure(RHO).s_matrix(st, [1e-3, 2e-3], [[0.5, 0.5], [0.5, 0.5]])


# ---------------------------------------------------------------------------------------------
# Diffusion


def test_constant_diffusion():
    _, _, st = heap_column(nz=5)
    c = np.full((2, 5), 0.5)
    d = ConstantDiffusion(1.4e-6)
    np.testing.assert_array_equal(d.value(st, c, [1e-3, 2e-3]), 1.4e-6)
    np.testing.assert_array_equal(d.derivative(st, c, [1e-3, 2e-3]), np.zeros((2, 5)))
    with pytest.raises(ValueError, match="D must be"):
        ConstantDiffusion(0.0)


def test_shear_diffusion_against_hand_values_and_where_the_flow_stops():
    gd = np.array([0.0, 12.0, 31.0])
    st = LocalState(shear_rate=gd)
    a = np.array([1e-3, 2e-3, 3e-3])
    c = np.array([[0.2, 0.5, 1 / 3], [0.3, 0.25, 1 / 3], [0.5, 0.25, 1 / 3]])
    d = ShearDiffusion(C=0.042).value(st, c, a)
    for m in (1, 2):
        dbar = sum(c[i, m] * a[i] for i in range(3))                       # hand
        assert d[m] == pytest.approx(0.042 * gd[m] * dbar**2, rel=1e-15)   # measured 0
    assert d[0] == 0.0                         # no flow, no diffusion
    assert d[2] == pytest.approx(0.042 * 31.0 * 2e-3**2, rel=1e-15)   # dbar = 2 mm; measured 0


def test_shear_diffusion_derivative_against_finite_differences():
    rng = np.random.default_rng(3)
    a = np.array([0.7e-3, 1.3e-3, 2.9e-3])
    c = rng.dirichlet(np.ones(3), size=6).T
    st = LocalState(shear_rate=rng.uniform(1.0, 40.0, 6))
    law = ShearDiffusion(C=0.05)
    exact = law.derivative(st, c, a)
    assert exact.shape == (3, 6)
    h = 1e-6
    for k in range(3):
        dc = np.zeros_like(c)
        dc[k] = h
        fd = (law.value(st, c + dc, a) - law.value(st, c - dc, a)) / (2 * h)
        # D is quadratic in c, so central differences are exact up to round-off: measured 2e-10
        np.testing.assert_allclose(exact[k], fd, rtol=2e-9)
    # and the closed form 2 C gammadot dbar a_k (hand, one point)
    dbar = float(a @ c[:, 0])
    assert exact[2, 0] == pytest.approx(2 * 0.05 * st.shear_rate[0] * dbar * a[2],
                                      rel=1e-15)                  # measured 0


def test_shear_diffusion_refuses_bad_input():
    with pytest.raises(ValueError, match="C must be"):
        ShearDiffusion(C=-0.04)
    with pytest.raises(ValueError, match="needs the local state"):
        ShearDiffusion().value(None, [[0.5], [0.5]], [1e-3, 2e-3])
    with pytest.raises(ValueError, match="one row per class"):
        ShearDiffusion().value(LocalState(shear_rate=[1.0]), [[1.0]], [1e-3, 2e-3])


# ---------------------------------------------------------------------------------------------
# Constant B: the paper's law, unchanged


def test_constant_b_is_the_log_ratio_law_exactly():
    _, _, st = heap_column(nz=7)
    a = np.array([1.0, 2.0, 3.0])
    ref = s_matrix(a, LogRatioLaw(0.26))                       # reference: LogRatioLaw
    got = ConstantB().s_matrix(st, a)
    assert got.shape == (3, 3, 7)
    for m in range(7):
        np.testing.assert_allclose(got[..., m], ref, rtol=1e-15, atol=0)   # measured 0
    np.testing.assert_allclose(ConstantB(0.1).s_matrix(None, a), s_matrix(a, 0.1), rtol=1e-15,
                               atol=0)


def test_constant_b_warns_and_refuses_like_eq_2_3():
    with pytest.warns(PercolationWarning, match=r"\(1, 4\)"):
        ConstantB().s_matrix(None, [1.0, 4.0])
    with pytest.raises(ValueError, match="B must be"):
        ConstantB(-0.1)
    with pytest.raises(ValueError, match="distinct"):
        ConstantB().s_matrix(None, [1.0, 1.0])


# ---------------------------------------------------------------------------------------------
# Trewhela, Ancey & Gray (2021)


def trewhela_hand(B, C, E, rho, g, gammadot, p, ds, dl, phi_l):
    """f_sl = B rho g gammadot dbar^2 / (C rho g dbar + p) F, F = (R-1) + E phi_l (R-1)^2."""
    dbar = phi_l * dl + (1 - phi_l) * ds
    R = dl / ds
    F = (R - 1) + E * phi_l * (R - 1) ** 2
    return B * rho * g * gammadot * dbar**2 / (C * rho * g * dbar + p) * F


def test_trewhela_against_hand_values():
    gd = np.array([5.0, 20.0])
    p = np.array([80.0, 15.0])
    st = LocalState(shear_rate=gd, pressure=p, gravity=GN)
    a = np.array([1e-3, 2.5e-3])
    c = np.array([[0.7, 0.2], [0.3, 0.8]])                 # small, large
    law = TrewhelaPressure(density=RHO)
    s = law.s_matrix(st, a, c, warn=False)
    w = percolation_velocities(law, st, a, c, warn=False)
    for m in range(2):
        f = trewhela_hand(0.3744, 0.2712, 2.0957, RHO, GN, gd[m], p[m], 1e-3, 2.5e-3, c[1, m])
        assert s[1, 0, m] == pytest.approx(f / gd[m], rel=2e-15)            # measured 2.2e-16
        assert s[0, 1, m] == -s[1, 0, m] and s[0, 0, m] == 0.0
        # Gray-Thornton form: w_l = f_sl phi_s, w_s = -f_sl phi_l (measured 2.2e-16)
        assert w[1, m] == pytest.approx(f * c[0, m], rel=2e-15)
        assert w[0, m] == pytest.approx(-f * c[1, m], rel=2e-15)


def test_trewhela_is_finite_at_the_free_surface():
    """At p = 0 the law's own C rho g dbar regularises it: S_ls = B dbar F / C (hand)."""
    _, _, st = heap_column()
    a = np.array([1e-3, 2e-3])
    c = np.full((2, st.shape[0]), 0.5)
    s = TrewhelaPressure(density=RHO).s_matrix(st, a, c, warn=False)
    assert np.all(np.isfinite(s))
    dbar, F = 1.5e-3, 1.0 + 2.0957 * 0.5
    assert s[1, 0, -1] == pytest.approx(0.3744 * dbar * F / 0.2712, rel=2e-15)  # 2.0e-16
    # deeper is slower: S falls as p grows
    assert np.all(np.diff(s[1, 0]) > 0)


def test_trewhela_at_fixed_pressure_is_eq_2_3_to_first_order_in_the_size_ratio():
    """With E = 0 and fixed p, S_ls = K (R - 1) a_s with K = B rho g dbar^2 / ((C rho g dbar
    + p) a_s); eq. 2.3 has K ln R a_s. Reference: LogRatioLaw with that K."""
    p, ds = 40.0, 1e-3
    st = LocalState(shear_rate=[10.0], pressure=[p], gravity=GN)
    law = TrewhelaPressure(density=RHO, E=0.0)
    for eps, tol in ((1e-2, 1e-2), (1e-3, 1e-3)):        # measured 5.0e-3 and 5.0e-4 = eps/2
        a = np.array([ds, ds * (1 + eps)])
        c = np.array([[0.5], [0.5]])
        dbar = float(a.mean())
        K = 0.3744 * RHO * GN * dbar**2 / ((0.2712 * RHO * GN * dbar + p) * ds)
        ref = s_matrix(a, LogRatioLaw(K))[1, 0]
        got = law.s_matrix(st, a, c, warn=False)[1, 0, 0]
        assert got == pytest.approx(ref, rel=tol)


def test_trewhela_derivative_against_finite_differences():
    rng = np.random.default_rng(7)
    a = np.array([0.8e-3, 1.5e-3, 2.4e-3])
    c = rng.dirichlet(np.ones(3), size=4).T
    st = LocalState(shear_rate=np.ones(4), pressure=rng.uniform(0.0, 100.0, 4), gravity=GN)
    law = TrewhelaPressure(density=RHO)
    exact = law.s_matrix_derivative(st, a, c)
    assert exact.shape == (3, 3, 3, 4)
    h = 1e-7
    for k in range(3):
        dc = np.zeros_like(c)
        dc[k] = h
        fd = (law.s_matrix(st, a, c + dc, warn=False)
              - law.s_matrix(st, a, c - dc, warn=False)) / (2 * h)
        # measured 1.9e-9 of the largest entry (round-off of the differences)
        np.testing.assert_allclose(exact[:, :, k], fd, rtol=0, atol=2e-8 * np.abs(fd).max())


def test_trewhela_velocities_conserve_volume_and_the_large_rise():
    _, _, st = heap_column()
    a = np.array([1e-3, 2e-3, 3e-3])
    c = np.random.default_rng(1).dirichlet(np.ones(3), size=st.shape[0]).T
    w = percolation_velocities(TrewhelaPressure(density=RHO), st, a, c, warn=False)
    # sum_i w_i c_i = 0: round-off, measured 1.4e-17 against w up to 0.65 m/s
    np.testing.assert_allclose((w * c).sum(axis=0), 0.0, atol=1e-16)
    assert np.all(w[-1] > 0) and np.all(w[0] < 0)


def test_trewhela_refuses_bad_input_and_warns_outside_its_range():
    with pytest.raises(TypeError):
        TrewhelaPressure()                                   # rho* is required
    for bad in (dict(C=0.0), dict(B=-1.0), dict(E=-0.1), dict(inertial_range=(0.1, 0.01))):
        with pytest.raises(ValueError):
            TrewhelaPressure(density=RHO, **bad)
    with pytest.raises(ValueError, match="density"):
        TrewhelaPressure(density=-1.0)
    _, _, st = heap_column()
    a = [1e-3, 2e-3]
    with pytest.raises(ValueError, match="concentrations"):
        TrewhelaPressure(density=RHO).s_matrix(st, a)
    with pytest.raises(ValueError, match="mean diameter"):
        TrewhelaPressure(density=RHO).s_matrix(st, a, np.zeros((2, st.shape[0])))
    c = np.full((2, st.shape[0]), 0.5)
    with pytest.warns(PercolationWarning, match="inertial number outside the fitted range"):
        TrewhelaPressure(density=RHO).s_matrix(st, a, c)
    with pytest.warns(PercolationWarning, match=r"\(0.001, 0.005\)"):
        TrewhelaPressure(density=RHO, size_range=(1.0, 3.0), inertial_range=None).s_matrix(
            st, [1e-3, 5e-3], c)


# ---------------------------------------------------------------------------------------------
# Jing et al. (2021) force over an I-dependent drag


def jing_hand(a_l, a_s, gd, dgd, p, dpdz, inertial, rho, gn, fk):
    """S_ls from the force balance, scalars only (independent of the module)."""
    R = a_l / a_s
    fg = (1 - 1.43 * math.exp(-R / 0.92)) * (1 + 3.55 * math.exp(-R / 2.94))
    mu = 0.364 + (0.772 - 0.364) / (0.434 / inertial + 1)
    cd = 2.0 - 7.0 * math.exp(-2.6 * R) + 0.57 * inertial * R
    volume = math.pi * a_l**3 / 6
    force = volume * (-fg * dpdz + fk * p / gd * dgd) - rho * volume * gn
    eta = mu * p / gd
    w = force / (cd * math.pi * eta * a_l)                  # terminal velocity [m/s]
    return w / gd


def test_jing_f_g_hand_values():
    law = JingInertial(kinematic=0.0)
    for R in (1.0, 2.0, 3.5):
        hand = (1 - 1.43 * math.exp(-R / 0.92)) * (1 + 3.55 * math.exp(-R / 2.94))
        assert law.f_g(R) == pytest.approx(hand, rel=1e-15)       # measured 0
    # near neutral at R = 1 under lithostatic pressure: f_g(1) phi = 1.826 x 0.55 = 1.004
    assert law.f_g(1.0) * 0.55 == pytest.approx(1.0, abs=0.01)


def test_jing_against_the_force_balance_by_hand():
    gd = np.array([8.0, 25.0])
    dgd = np.array([900.0, -300.0])
    p = np.array([60.0, 20.0])
    inertial = np.array([0.03, 0.08])
    st = LocalState(shear_rate=gd, pressure=p, inertial_number=inertial,
                    shear_rate_gradient=dgd, pressure_gradient=-PHI * RHO * GN,
                    density=RHO, gravity=GN)
    a = np.array([1e-3, 2e-3, 3e-3])
    fk = 0.7                                   # a user's f_k (none is published here)
    s = JingInertial(kinematic=fk).s_matrix(st, a, warn=False)
    for m in range(2):
        for i, j in ((1, 0), (2, 0), (2, 1)):
            hand = jing_hand(a[i], a[j], gd[m], dgd[m], p[m], -PHI * RHO * GN, inertial[m],
                             RHO, GN, fk)
            assert s[i, j, m] == pytest.approx(hand, rel=8e-15)   # measured 7.8e-16
            assert s[j, i, m] == -s[i, j, m]
    assert np.all(np.diagonal(s) == 0)


def test_jing_shear_gradient_term():
    """Uniform shear: no kinematic part. A gradient pushes large grains towards more shear
    (Jing et al. 2021), by a_l^2 f_k (gammadot'/gammadot) / (6 c_d mu) (hand)."""
    base = dict(pressure=[50.0, 50.0], inertial_number=[0.05, 0.05],
                pressure_gradient=-PHI * RHO * GN, density=RHO, gravity=GN)
    a = [1e-3, 2e-3]
    uniform = LocalState(shear_rate=[10.0, 10.0], shear_rate_gradient=[0.0, 0.0], **base)
    sheared = LocalState(shear_rate=[10.0, 10.0], shear_rate_gradient=[500.0, -500.0], **base)
    s0 = JingInertial(kinematic=0.0).s_matrix(uniform, a, warn=False)
    s1 = JingInertial(kinematic=lambda R: 0.5 * (R - 1)).s_matrix(uniform, a, warn=False)
    np.testing.assert_array_equal(s0, s1)
    s2 = JingInertial(kinematic=lambda R: 0.5 * (R - 1)).s_matrix(sheared, a, warn=False)
    mu = 0.364 + 0.408 / (0.434 / 0.05 + 1)
    cd = 2.0 - 7.0 * math.exp(-5.2) + 0.57 * 0.05 * 2
    kin = 2e-3**2 * 0.5 * (500.0 / 10.0) / (6 * cd * mu)
    assert s2[1, 0, 0] - s0[1, 0, 0] == pytest.approx(kin, rel=3e-15)     # measured 3.3e-16
    assert s2[1, 0, 1] - s0[1, 0, 1] == pytest.approx(-kin, rel=3e-15)


def test_jing_free_surface_and_standing_layer():
    _, gd, st = heap_column()
    a = [1e-3, 2e-3]
    s = JingInertial(kinematic=0.3).s_matrix(st, a, warn=False)
    assert np.all(np.isfinite(s)) and np.all(s[1, 0] > 0)       # large rise everywhere
    # where the layer stands still the kinematic part is dropped, S stays finite
    still = LocalState(shear_rate=[0.0], pressure=[50.0], inertial_number=[0.0],
                       shear_rate_gradient=[100.0], pressure_gradient=-PHI * RHO * GN,
                       density=RHO, gravity=GN)
    s_still = JingInertial(kinematic=0.3).s_matrix(still, a, warn=False)
    s_grav = JingInertial(kinematic=0.0).s_matrix(still, a, warn=False)
    np.testing.assert_array_equal(s_still, s_grav)
    # no pressure floor: zero pressure at a flowing point is refused
    bare = LocalState(shear_rate=[5.0], pressure=[0.0], inertial_number=[0.05],
                      shear_rate_gradient=[0.0], pressure_gradient=-PHI * RHO * GN,
                      density=RHO, gravity=GN)
    with pytest.raises(ValueError, match="zero pressure"):
        JingInertial(kinematic=0.0).s_matrix(bare, a, warn=False)


def test_jing_refuses_bad_input_and_warns_outside_its_range():
    with pytest.raises(TypeError):
        JingInertial()                                   # f_k is required
    with pytest.raises(ValueError, match="c_d > 0"):
        JingInertial(kinematic=0.0, drag=(0.5, 7.0, 2.6, 0.57))   # c_d(1) = -0.02
    with pytest.raises(ValueError, match="friction"):
        JingInertial(kinematic=0.0, friction=(0.8, 0.4, 0.4))
    with pytest.raises(ValueError, match="4 entries"):
        JingInertial(kinematic=0.0, drag=(2.0, 7.0))
    with pytest.raises(TypeError):
        JingInertial(kinematic="large")
    with pytest.raises(ValueError, match="needs the local inertial_number"):
        JingInertial(kinematic=0.0).s_matrix(
            LocalState(shear_rate=[1.0], pressure=[1.0], pressure_gradient=[-1.0],
                       density=RHO, gravity=GN), [1e-3, 2e-3])
    with pytest.raises(ValueError, match="non-finite"):
        _, _, st = heap_column()
        JingInertial(kinematic=lambda R: np.nan * R).s_matrix(st, [1e-3, 2e-3], warn=False)
    _, _, st = heap_column()
    with pytest.warns(PercolationWarning, match="JingInertial: .* inertial number outside"):
        JingInertial(kinematic=0.0).s_matrix(st, [1e-3, 2e-3])


# ---------------------------------------------------------------------------------------------
# Tabulated B(I)


DEM_TABLE = ([0.26, 0.41, 0.66], [0.091, 0.063, 0.039])   # docs/dem.md, steady runs


def test_tabulated_b_interpolates_between_the_dem_runs():
    law = TabulatedB(*DEM_TABLE)
    np.testing.assert_allclose(law.value(DEM_TABLE[0]), DEM_TABLE[1], rtol=2e-15)  # 2.2e-16
    # power law between entries: B at the geometric mean of I is the geometric mean (hand)
    i_mid = math.sqrt(0.26 * 0.41)
    assert law.value(i_mid) == pytest.approx(math.sqrt(0.091 * 0.063), rel=1e-15)  # measured 0
    lin = TabulatedB(*DEM_TABLE, interpolation="linear")
    assert lin.value(0.335) == pytest.approx(0.5 * (0.091 + 0.063), rel=1e-15)  # measured 0
    # clamped beyond the ends (exp of log: measured 0 and 1.8e-16)
    assert law.value(0.01) == pytest.approx(0.091, rel=2e-15)
    assert law.value(2.0) == pytest.approx(0.039, rel=2e-15)


def test_tabulated_b_with_one_value_is_constant_b():
    _, _, st = heap_column()
    a = [1.0, 2.0, 3.0]
    flat = TabulatedB([0.001, 10.0], [0.26, 0.26])
    # reference: ConstantB (so LogRatioLaw); differs by the order of one product: 1.3e-16
    np.testing.assert_allclose(flat.s_matrix(st, a, warn=False), ConstantB().s_matrix(st, a),
                               rtol=1e-15, atol=0)


def test_tabulated_b_follows_the_local_inertial_number():
    st = LocalState(shear_rate=[1.0, 1.0], inertial_number=[0.26, 0.66])
    s = TabulatedB(*DEM_TABLE).s_matrix(st, [1e-3, 2e-3], warn=False)
    ref = s_matrix([1e-3, 2e-3], LogRatioLaw(1.0))[1, 0]
    assert s[1, 0, 0] == pytest.approx(0.091 * ref, rel=2e-15)     # measured 0
    assert s[1, 0, 1] == pytest.approx(0.039 * ref, rel=2e-15)     # measured 2.5e-16


def test_tabulated_b_warns_when_it_clamps_and_refuses_bad_tables():
    _, _, st = heap_column()
    with pytest.warns(PercolationWarning, match="clamped"):
        TabulatedB(*DEM_TABLE).s_matrix(st, [1e-3, 2e-3])
    with pytest.raises(ValueError, match="increasing"):
        TabulatedB([0.4, 0.2], [0.1, 0.1])
    with pytest.raises(ValueError, match="same length"):
        TabulatedB([0.1, 0.2, 0.3], [0.1, 0.1])
    with pytest.raises(ValueError, match="> 0"):
        TabulatedB([0.1, 0.2], [0.0, 0.1])
    TabulatedB([0.1, 0.2], [0.0, 0.1], interpolation="linear")      # allowed there
    with pytest.raises(AttributeError, match="immutable"):
        TabulatedB(*DEM_TABLE).B = [0.1, 0.1, 0.1]
    with pytest.raises(ValueError, match="interpolation"):
        TabulatedB([0.1, 0.2], [0.1, 0.1], interpolation="cubic")
    with pytest.raises(ValueError, match="needs the local inertial_number"):
        TabulatedB(*DEM_TABLE).s_matrix(LocalState(shear_rate=[1.0]), [1e-3, 2e-3])


# ---------------------------------------------------------------------------------------------
# How a problem and a scheme use them


def test_closures_bundle_and_normalisers():
    bundle = Closures(diffusion=1.4e-6)
    assert bundle.segregation == ConstantB(0.26)
    assert bundle.diffusion == ConstantDiffusion(1.4e-6)
    assert as_segregation(0.1) == ConstantB(0.1)
    assert as_segregation(LogRatioLaw(0.2)) == ConstantB(0.2)
    law = TrewhelaPressure(density=RHO)
    assert as_segregation(law) is law
    assert as_diffusion(ShearDiffusion()) == ShearDiffusion(0.042)
    table = TabulatedLaw([1.0, 2.0], [[0.0, -0.2], [0.2, 0.0]])
    assert as_segregation(table) == SizeLaw(table)
    with pytest.raises(TypeError):
        as_segregation("0.26")
    with pytest.raises(TypeError):
        as_diffusion(None)
    with pytest.raises(TypeError, match="law must be a callable"):
        SizeLaw(0.26)


def test_factored_forms_are_the_s_matrix():
    """law(a_i, a_j) times b at every point of a heap column against S written out by hand:
    B min(a_i, a_j) ln(a_i/a_j) for ConstantB (B = 0.26) and for TabulatedB with B(I)
    interpolated log-log in the table and held at its ends (np.interp), the table itself for
    SizeLaw (measured 0 to 1.4e-16 relative), and for TrewhelaPressure its own s_matrix,
    computed another way: its S at p = 0 times C rho* g dbar / (C rho* g dbar + p) (8.8e-17).
    The state-independent laws have b = None (1); Trewhela's b is 1 at the free surface and
    falls with the pressure (hand: p = 0)."""
    _, _, st = heap_column()
    a, c = np.array([1e-3, 2e-3, 3e-3]), np.array([0.2, 0.3, 0.5])
    field = np.broadcast_to(c[:, None], (3,) + st.shape)
    pair = np.minimum(a[:, None], a[None, :]) * np.log(a[:, None] / a[None, :])
    table = 0.2 * pair
    inertial, values = (np.asarray(v, float) for v in DEM_TABLE)
    b_hand = np.exp(np.interp(np.log(st.inertial_number), np.log(inertial), np.log(values)))
    trewhela = TrewhelaPressure(density=RHO)
    cases = [(ConstantB(), 0.26 * pair[:, :, None]),
             (SizeLaw(TabulatedLaw(a, table)), table[:, :, None]),
             (TabulatedB(*DEM_TABLE), pair[:, :, None] * b_hand),
             (trewhela, trewhela.s_matrix(st, a, field, warn=False))]
    for law, ref in cases:
        size, b = law.factored(st, a, c, warn=False)
        s = s_matrix(a, size)[:, :, None] * (1.0 if b is None else b)
        assert np.abs(s - ref).max() <= 1e-15 * np.abs(ref).max(), type(law).__name__
        assert (b is None) == (not isinstance(law, (TabulatedB, TrewhelaPressure)))
    b = trewhela.factored(st, a, c)[1]
    assert b[-1] == 1.0 and np.all(np.diff(b) > 0)          # z increases towards the surface


def test_factored_forms_refuse_what_they_cannot_represent():
    _, _, st = heap_column()
    a = [1e-3, 2e-3]
    with pytest.raises(ValueError, match="JingInertial cannot be written"):
        JingInertial(kinematic=0.0).factored(st, a)
    with pytest.raises(ValueError, match=r"one composition c of shape \(2,\)"):
        TrewhelaPressure(density=RHO).factored(st, a, np.full((2, st.shape[0]), 0.5))
    with pytest.raises(ValueError, match="needs the local inertial_number"):
        TabulatedB(*DEM_TABLE).factored(LocalState(shear_rate=[1.0]), a)


def test_tabulated_b_has_a_repr_that_names_its_table():
    """The problems' records and checkpoint fingerprints hold the closures' repr: it must
    not depend on the object's address."""
    assert repr(TabulatedB(*DEM_TABLE)) == ("TabulatedB(inertial_numbers=[0.26, 0.41, 0.66], "
                                            "B=[0.091, 0.063, 0.039], interpolation='loglog')")


def test_every_closure_on_a_heap_field_has_the_scheme_shapes():
    """On an (nx, nz) field: S is (n, n, nx, nz), antisymmetric; D is (nx, nz), dD/dc is
    (n, nx, nz); the velocities conserve volume (round-off: measured 1.4e-17 at most, with
    Trewhela's w up to 0.88 m/s)."""
    x = np.linspace(0.0, 0.4, 5)[:, None]
    zeta = np.linspace(-1.0, 0.0, 8)[None, :]
    gd = 30.0 * np.exp(2.3 * zeta) * (1.0 - x / 0.5)
    st = LocalState.lithostatic(0.01 * zeta[0], 0.0, gd, density=RHO, solid_fraction=PHI,
                                angle=ANGLE, mean_diameter=2e-3, axis=1)
    a = np.array([1e-3, 2e-3, 3e-3])
    c = np.random.default_rng(5).dirichlet(np.ones(3), size=(5, 8)).transpose(2, 0, 1)
    laws = [ConstantB(), TrewhelaPressure(density=RHO), JingInertial(kinematic=0.2),
            TabulatedB(*DEM_TABLE)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PercolationWarning)
        for law in laws:
            s = law.s_matrix(st, a, c)
            assert s.shape == (3, 3, 5, 8)
            np.testing.assert_array_equal(s, -np.swapaxes(s, 0, 1))
            w = percolation_velocities(law, st, a, c)
            assert w.shape == (3, 5, 8)
            np.testing.assert_allclose((w * c).sum(axis=0), 0.0, atol=1e-16)
    assert ShearDiffusion().value(st, c, a).shape == (5, 8)
    assert ShearDiffusion().derivative(st, c, a).shape == (3, 5, 8)


def test_closures_import_no_fipy():
    code = ("import sys; import fipy_seg.physics.closures\n"
            "assert 'fipy' not in sys.modules, 'FiPy was imported'\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr


def test_a_changing_feed_warns_where_the_closures_follow_the_composition():
    """The closures are taken at the feed's composition at t = 0: a ClosureWarning where
    they depend on it (D = C gammadot dbar^2) and the feed changes; none for the constants."""
    import warnings as _warnings

    from fipy_seg.geometries.heap import HeapProblem
    from fipy_seg.physics.closures import ClosureWarning

    def feed(t):
        return [0.5, 0.5] if t < 1.0 else [0.3, 0.7]

    flow = dict(L=0.4, delta=0.012, q=8e-4, nx=20, nz=8)
    with pytest.warns(ClosureWarning, match="by up to 0.2"):
        HeapProblem([1e-3, 2e-3], feed, diffusion=ShearDiffusion(), **flow)
    with _warnings.catch_warnings():
        _warnings.simplefilter("error", ClosureWarning)
        HeapProblem([1e-3, 2e-3], feed, D=1e-6, **flow)
        HeapProblem([1e-3, 2e-3], [0.5, 0.5], diffusion=ShearDiffusion(), **flow)
