import numpy as np

from fipy_seg.physics.percolation import s_matrix
from fipy_seg.schemes.pairflux import PairFlux, fitted_weight, shared_weight


def _random_case(n=6, faces=9, seed=3):
    rng = np.random.default_rng(seed)
    s = s_matrix(np.sort(rng.uniform(0.6, 1.8, n)))
    shear = rng.uniform(1.0, 300.0, faces)
    lower = rng.dirichlet(np.ones(n), faces).T
    upper = rng.dirichlet(np.ones(n), faces).T
    return s, shear, lower, upper


def test_weight_limits_and_series_continuity():
    """Against closed forms (independent): w(0) = 1/2; w(1e3) = 1 - 1e-3 (e^-1000 is below
    round-off); on both sides of the switch to the series at P = 1e-3 the Taylor series
    1/2 + P/12 - P^3/720 + P^5/30240 (truncation 1e-21); w(2) = 1/(1 - e^-2) - 1/2."""
    assert fitted_weight(0.0) == 0.5
    assert abs(fitted_weight(1e3) - (1 - 1e-3)) < 1e-15                  # measured 0
    p = np.array([0.999e-3, 1.001e-3])
    series = 0.5 + p / 12 - p**3 / 720 + p**5 / 30240
    # measured 0 below the switch, 7.4e-14 above it (cancellation in the closed form)
    np.testing.assert_allclose(fitted_weight(p), series, rtol=0, atol=5e-13)
    np.testing.assert_allclose(fitted_weight(np.array([2.0])),
                               1 / (1 - np.exp(-2.0)) - 0.5, rtol=1e-14)   # measured 0


def test_pair_fluxes_cancel_across_classes():
    """Conservation law (exact for the scheme): the pair fluxes sum to zero on every face,
    to round-off of max |j| (measured 7e-17 and 1.7e-16 of it)."""
    s, shear, lower, upper = _random_case()
    for fitted in (True, False):
        j = PairFlux(s, shear, np.full(9, 0.01), 1.0, fitted).flux(lower, upper)
        np.testing.assert_allclose(j.sum(axis=0), 0.0, atol=1e-14 * np.abs(j).max())


def test_flux_equals_pair_sum_definition():
    """Against the pair sum written out here (an independent implementation of its
    definition): round-off, measured 2.1e-16 relative."""
    s, shear, lower, upper = _random_case(n=3, faces=1)
    h, w = 0.05, None
    j = PairFlux(s, shear, np.array([h]), 1.0).flux(lower, upper)
    expect = np.zeros(3)
    for i in range(3):
        for k in range(3):
            if s[i, k] == 0:
                continue
            w = fitted_weight(abs(s[i, k]) * shear[0] * h)
            up_i = w if s[i, k] > 0 else 1 - w       # rising member: weight w from below
            ci = up_i * lower[i, 0] + (1 - up_i) * upper[i, 0]
            ck = (1 - up_i) * lower[k, 0] + up_i * upper[k, 0]
            expect[i] += shear[0] * s[i, k] * ci * ck
    np.testing.assert_allclose(j[:, 0], expect, rtol=1e-13)


def test_jacobian_matches_finite_differences():
    """Against central differences with step 1e-7 (independent; their own error is round-off,
    about 1e-16 |j| / 1e-7): measured 4.8e-9 at most."""
    s, shear, lower, upper = _random_case(n=4, faces=3)
    pf = PairFlux(s, shear, np.full(3, 0.02), 1.0)
    d_lower, d_upper = pf.jacobian(lower, upper)
    eps = 1e-7
    for j in range(4):
        dl = np.zeros_like(lower)
        dl[j] = eps
        fd = (pf.flux(lower + dl, upper) - pf.flux(lower - dl, upper)) / (2 * eps)
        np.testing.assert_allclose(d_lower[:, j, :], fd, rtol=0, atol=1e-8)  # measured 2.8e-9
        fd = (pf.flux(lower, upper + dl) - pf.flux(lower, upper - dl)) / (2 * eps)
        np.testing.assert_allclose(d_upper[:, j, :], fd, rtol=0, atol=1e-8)  # measured 4.8e-9


def test_shared_weight_log_flux_matches_its_dense_definition():
    """The O(n) shared-weight flux against its dense pair sum written out here (independent
    implementation; round-off), its conservation (exact), and its Jacobian-vector product
    against central differences (step 1e-7, round-off error about 1e-9)."""
    from fipy_seg.schemes.pairflux import SharedWeightLogFlux

    rng = np.random.default_rng(5)
    a = rng.uniform(0.5, 2.0, 7)                     # unsorted on purpose
    s, shear, lower, upper = s_matrix(a), rng.uniform(1, 100, 4), *_random_case(7, 4)[2:]
    f = SharedWeightLogFlux(a, 0.26, shear, np.full(4, 0.01), 1.0)
    w = f.w
    dense = np.zeros((7, 4))
    for i in range(7):
        for j in range(7):
            rise = s[i, j] > 0
            ci = (w if rise else 1 - w) * lower[i] + (1 - w if rise else w) * upper[i]
            cj = (1 - w if rise else w) * lower[j] + (w if rise else 1 - w) * upper[j]
            dense[i] += shear * s[i, j] * ci * cj
    np.testing.assert_allclose(f.flux(lower, upper), dense, rtol=0, atol=1e-14)  # measured 4.4e-16
    np.testing.assert_allclose(f.flux(lower, upper).sum(axis=0), 0.0, atol=1e-14)  # 7.4e-16
    d_lo, d_up = rng.normal(size=(7, 4)), rng.normal(size=(7, 4))
    eps = 1e-7
    fd = (f.flux(lower + eps * d_lo, upper + eps * d_up)
          - f.flux(lower - eps * d_lo, upper - eps * d_up)) / (2 * eps)
    np.testing.assert_allclose(f.jvp(lower, upper, d_lo, d_up), fd, rtol=0,
                               atol=1e-8)                                  # measured 1.7e-9


def test_linearisations_give_the_coefficients_and_the_jacobians_products():
    """linearize() of both fluxes: its coefficients are coefficients()'s to the bit (the
    same products), and its Jacobian-vector product is the dense Jacobian's (PairFlux, an
    independent assembly; measured 1.6e-16 of max |J d|) or central differences of the
    flux (the log-ratio flux, step 1e-6; measured 3.2e-11 of it)."""
    from fipy_seg.schemes.pairflux import SharedWeightLogFlux

    s, shear, lower, upper = _random_case(n=5, faces=4)
    rng = np.random.default_rng(9)
    d_lo, d_up = rng.normal(size=(2, 5, 4))
    pf = PairFlux(s, shear, np.full(4, 0.02), 1.0)
    jvp, a_lower, a_upper = pf.linearize(lower, upper)
    assert all(np.array_equal(x, y) for x, y in zip((a_lower, a_upper),
                                                    pf.coefficients(lower, upper)))
    j_lo, j_up = pf.jacobian(lower, upper)
    dense = np.einsum("ijf,jf->if", j_lo, d_lo) + np.einsum("ijf,jf->if", j_up, d_up)
    np.testing.assert_allclose(jvp(d_lo, d_up), dense, rtol=0,
                               atol=1.5e-15 * np.abs(dense).max())
    a = rng.uniform(0.5, 2.0, 5)
    f = SharedWeightLogFlux(a, 0.26, shear, np.full(4, 0.01), 1.0)
    jvp, a_lower, a_upper = f.linearize(lower, upper)
    assert all(np.array_equal(x, y) for x, y in zip((a_lower, a_upper),
                                                    f.coefficients(lower, upper)))
    eps = 1e-6
    fd = (f.flux(lower + eps * d_lo, upper + eps * d_up)
          - f.flux(lower - eps * d_lo, upper - eps * d_up)) / (2 * eps)
    np.testing.assert_allclose(jvp(d_lo, d_up), fd, rtol=0, atol=3e-10 * np.abs(fd).max())


def _class_coefficients(weight_shear, s, shear, b, h, D, v, lower, upper):
    """dG_i/dc_L,i and dG_i/dc_U,i of every class on every face (the other classes
    frozen) for G_i = J_i + v (alpha c_L + (1 - alpha) c_U) - D (c_U - c_L) / h, the pair
    flux carrying gammadot b and the shared weight from ``weight_shear``."""
    w = shared_weight(float(np.abs(s).max()), weight_shear, h, D, v)
    a_lower, a_upper = PairFlux(s, shear * b, h, D, weight=w).coefficients(lower, upper)
    alpha = np.where(v >= 0, w, 1.0 - w)
    diffusion = np.divide(D, h)
    return a_lower + v * alpha + diffusion, a_upper + v * (1.0 - alpha) - diffusion


def test_the_shared_weight_keeps_every_class_an_m_matrix_with_face_closures():
    """Faces with their own D (0 on every seventh) and segregation factor b (1e-3..1e3), and
    a mean flow either way: each class's coefficients satisfy dG/dc_U <= 0 <= dG/dc_L, the
    M-matrix inequalities derived in docs/numerics.md, checked here face by face (measured:
    dG/dc_U at most -6.8e-9 m/s where D > 0, dG/dc_L at least 8.4e-8; both reach 0 where
    D = 0, where the weight is upwind). With the weight's Peclet number taken from gammadot
    alone, b left out, they fail on 159 of the 400 faces: the product must enter both."""
    rng = np.random.default_rng(4)
    faces = 400
    s = s_matrix(np.sort(rng.uniform(0.6e-3, 1.8e-3, 5)))
    shear = rng.uniform(1.0, 300.0, faces)
    b = 10.0 ** rng.uniform(-3.0, 3.0, faces)
    D = 10.0 ** rng.uniform(-9.0, -5.0, faces)
    D[::7] = 0.0
    v = rng.normal(0.0, 1e-3, faces)
    lower, upper = rng.dirichlet(np.ones(5), (2, faces)).transpose(0, 2, 1)
    case = (s, shear, b, np.full(faces, 2.5e-4), D, v, lower, upper)
    d_lower, d_upper = _class_coefficients(shear * b, *case)
    assert d_lower.min() >= 0 and d_upper.max() <= 0
    d_lower, d_upper = _class_coefficients(shear, *case)
    assert ((d_lower < 0) | (d_upper > 0)).any(axis=0).sum() > 100


def test_the_shared_weight_where_d_vanishes():
    """D = 0: upwind (w = 1) where anything moves, 1/2 where nothing does (every coefficient
    of such a face vanishes); no division by zero (closed forms, measured exact)."""
    w = shared_weight(0.1, np.array([0.0, 2.0, 0.0, 1.0]), np.ones(4),
                      np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1e-3, 0.0]))
    np.testing.assert_array_equal(w[:3], [0.5, 1.0, 1.0])
    assert w[3] == fitted_weight(np.array([0.1]))[0]

