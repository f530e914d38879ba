"""The batched kernels of the column solvers, each against an independent computation: the
stacked tridiagonal factorisation against one dense solve per system, the band solve
against LAPACK's, the Krylov path's Jacobian products and the direct path's band Jacobian
against finite differences of the residual, the Krylov preconditioner against the exact
inverse where the classes do not interact, and the whole-layer stage solve against the
direct path's."""

import numpy as np
import pytest
from scipy.linalg import solve_banded

from fipy_seg.base.paper import FIGURE1_HEAP
from fipy_seg.geometries.heap import HeapProblem
from fipy_seg.linalg.newton import ConvergenceError, newton
from fipy_seg.linalg.tridiagonal import TridiagonalChain, Tridiagonals
from fipy_seg.schemes.flowing_layer import MarchReport, _KrylovColumns


D5 = np.linspace(1e-3, 3e-3, 5)
F5 = np.array([0.1, 0.3, 0.2, 0.25, 0.15])


def _systems(shape, seed, dominant):
    rng = np.random.default_rng(seed)
    lower, upper = rng.normal(size=(2,) + shape[:-2] + (shape[-2] - 1, shape[-1]))
    main = rng.normal(size=shape) + (4.0 if dominant else 0.0)
    return lower, main, upper


def _banded_solves(lower, main, upper, b):
    """Each system alone by scipy's banded solve (arrays (classes, cells, columns))."""
    x = np.empty(main.shape)
    for k in range(main.shape[0]):
        for m in range(main.shape[2]):
            band = np.zeros((3, main.shape[1]))
            band[0, 1:], band[1], band[2, :-1] = upper[k, :, m], main[k, :, m], lower[k, :, m]
            x[k, :, m] = solve_banded((1, 1), band, b[k, :, m])
    return x


def _chain_layout(a):
    return np.ascontiguousarray(a.transpose(2, 0, 1))


@pytest.mark.parametrize("dominant", [True, False])
def test_stacked_tridiagonals_equal_one_solve_per_system(dominant):
    """One dgttrf of all systems stacked and solved at once (dgttrs), and the chain's own
    factorisation solved without coupling, against scipy's banded solve of each system
    alone (independent; the same elimination): measured 0 (at once) and 1.8e-16, 5.3e-17
    of max |x| (the chain multiplies by the diagonal's reciprocal), diagonally dominant
    and with 85 rows interchanged by the pivoting."""
    shape = (4, 9, 6)                                     # (classes, cells, columns)
    lower, main, upper = _systems(shape, 7, dominant)
    b = np.random.default_rng(8).normal(size=shape)
    expect = _banded_solves(lower, main, upper, b)
    scale = np.abs(expect).max()
    np.testing.assert_allclose(Tridiagonals(lower, main, upper).solve(b), expect, rtol=0,
                               atol=1e-15 * scale)
    chain = TridiagonalChain(lower, main, upper)
    assert dominant or chain._swapped.sum() > 40
    got = chain.solve_chain(*np.zeros((2, shape[2], shape[0], shape[1])), _chain_layout(b))
    np.testing.assert_allclose(got.transpose(1, 2, 0), expect, rtol=0, atol=1e-15 * scale)


@pytest.mark.parametrize("dominant", [True, False])
def test_chain_of_tridiagonals_is_the_block_forward_substitution(dominant):
    """The compiled chain (each group's right-hand side plus element-wise products with the
    two groups solved before it, then its own LU applied) against the same recurrence
    with scipy's banded solve of each system alone (independent of the compiled loops):
    measured 1.9e-16 (dominant) and 6.2e-16 (pivoting) of max |x|."""
    shape = (4, 9, 6)
    lower, main, upper = _systems(shape, 7, dominant)
    rng = np.random.default_rng(9)
    b, first, second = rng.normal(size=(3,) + shape)
    expect = np.zeros(shape)
    for m in range(shape[2]):
        r = b[..., m] + (first[..., m] * expect[..., m - 1] if m else 0.0)
        r = r + (second[..., m] * expect[..., m - 2] if m > 1 else 0.0)
        expect[..., m] = _banded_solves(lower[..., m:m + 1], main[..., m:m + 1],
                                        upper[..., m:m + 1], r[..., None])[..., 0]
    got = TridiagonalChain(lower, main, upper).solve_chain(
        *(_chain_layout(a) for a in (first, second, b))).transpose(1, 2, 0)
    err = np.abs(got - expect).max() / np.abs(expect).max()
    assert err < 5e-15


def test_chain_factors_are_lapacks_and_a_zero_pivot_is_named():
    """The chain's factorisation against LAPACK's dgttrf of each system (independent; the
    same algorithm, so the same numbers): multipliers, both super-diagonals, the
    interchanges (51 rows) and 1 / U's diagonal equal to the bit; a singular system is
    refused naming the first of its zero pivots."""
    from scipy.linalg import lapack

    shape = (5, 7, 3)
    lower, main, upper = _systems(shape, 11, False)
    chain = TridiagonalChain(lower, main, upper)
    for k in range(shape[0]):
        for m in range(shape[2]):
            dl, d, du, du2, piv, info = lapack.dgttrf(lower[k, :, m], main[k, :, m],
                                                      upper[k, :, m])
            assert info == 0
            assert np.array_equal(chain._dl[m, k, :-1], dl)
            assert np.array_equal(chain._du[m, k, :-1], du)
            assert np.array_equal(chain._du2[m, k, :-2], du2)
            assert np.array_equal(chain._swapped[m, k, :-1],
                                  piv[:-1] != np.arange(1, shape[1]))
            assert np.array_equal(chain._inverse[m, k], 1.0 / d)
    singular = main.copy()
    # column 2: class 1 singular from cell 4 on, class 3 everywhere (a zero pivot at cell
    # 0 of class 3 comes later in the arrays' order than cell 4 of class 1)
    lower[1, 3:, 2] = upper[1, 3:, 2] = singular[1, 4:, 2] = 0.0
    lower[3, :, 2] = upper[3, :, 2] = singular[3, :, 2] = 0.0
    with pytest.raises(ConvergenceError, match=r"singular \(zero pivot at \(2, 1, 4\) of "
                                               r"\(column, class, cell\)\)"):
        TridiagonalChain(lower, singular, upper)


def test_stacked_tridiagonals_name_their_first_zero_pivot():
    """Tridiagonals stacks its systems group by group into one LAPACK dgttrf: a singular
    system is refused naming its zero pivot by (leading..., row) and group, the first in
    the stacked order (group 1's class 1 from row 2 on comes after group 0's, which is
    regular, and before group 1's class 2, singular everywhere). The chute's class-by-class
    Newton systems say what their rows are."""
    from fipy_seg.schemes.chute_cells import BorderedSteps

    lower, main, upper = _systems((3, 4, 2), 5, False)
    singular = main.copy()
    lower[1, 1:, 1] = upper[1, 1:, 1] = singular[1, 2:, 1] = 0.0
    lower[2, :, 1] = upper[2, :, 1] = singular[2, :, 1] = 0.0
    with pytest.raises(ConvergenceError, match=r"zero pivot at \(1, 2\) of group 1"):
        Tridiagonals(lower, singular, upper)
    # face rows with no coefficients: the running-mass rows alone cannot be solved
    with pytest.raises(ConvergenceError, match=r"classes' Newton systems on 3 cells \(class, "
                                               r"row 2k .*zero pivot at \(0, "):
        BorderedSteps(2, 3, np.ones(3), False).factor(np.zeros((2, 2)), np.zeros((2, 2)))


def _random_band(size: int, bands: int):
    """A random band matrix (``bands`` sub- and superdiagonals) in LAPACK's band storage,
    its dgbtrf factors and pivots, and the generator that made it; its pivoting interchanges
    most rows."""
    from scipy.linalg import lapack

    rng = np.random.default_rng(size)
    dense = np.triu(np.tril(rng.normal(size=(size, size)), bands), -bands)
    band = np.zeros((3 * bands + 1, size))
    for q in range(size):
        for r in range(max(0, q - bands), min(size, q + bands + 1)):
            band[2 * bands + r - q, q] = dense[r, q]
    lub, piv, info = lapack.dgbtrf(band, bands, bands)
    assert info == 0 and np.sum(piv != np.arange(size)) > size // 2
    return band, lub, piv, rng


@pytest.mark.parametrize("size, bands", [(30, 5), (126, 5), (400, 39)])
def test_band_solve_is_lapacks(size, bands):
    """The compiled band solve from LAPACK's dgbtrf factors against LAPACK's own dgbtrs
    (independent), random matrices whose pivoting interchanges most rows: measured 3.4e-16,
    2.9e-15 and 5.3e-15 of max |x| apart."""
    from scipy.linalg import lapack

    from fipy_seg.schemes.flowing_layer import _band_solve

    band, lub, piv, rng = _random_band(size, bands)
    b = rng.normal(size=size)
    expect = lapack.dgbtrs(lub, bands, bands, b, piv)[0]
    got = b.copy()
    _band_solve(lub, piv.astype(np.int32), bands, bands, got)
    assert np.abs(got - expect).max() < 5e-14 * np.abs(expect).max()


@pytest.mark.parametrize("size, bands", [(30, 5), (126, 5), (400, 19), (300, 31)])
def test_band_factor_is_lapacks(size, bands):
    """The compiled band factorisation (LAPACK's dgbtf2) against LAPACK's dgbtrf
    (independent), on random band matrices whose pivoting interchanges most rows: the same
    pivots, the factors the same to the bit for 5 bands (3 classes) and 3.3e-15, 6.2e-15 of
    their largest entry apart for 19 and 31 (OpenBLAS's rank-1 updates fuse multiply and
    add); a zero pivot is named by its band and unknown."""
    from fipy_seg.schemes.flowing_layer import _band_factor

    band, lub, piv, _ = _random_band(size, bands)
    mine, pivots = band[None].copy(), np.empty((1, size), dtype=np.int32)
    assert _band_factor(mine, bands, bands, pivots) == (-1, -1)
    assert np.array_equal(pivots[0], piv)
    if bands == 5:
        assert np.array_equal(mine[0], lub)
    else:
        assert np.abs(mine[0] - lub).max() < 5e-14 * np.abs(lub).max()
    singular = np.stack([band, band])
    singular[1, :, 7:10] = 0.0                      # three zero columns in the second band
    assert _band_factor(singular, bands, bands, np.empty((2, size), dtype=np.int32)) == (1, 7)


def test_the_sum_check_is_numpys_and_fails_on_nan():
    """The compiled largest |sum of classes - 1| against numpy's expression (the same
    numbers to the bit: the same order of sums), and NaN where a sum is NaN."""
    from fipy_seg.schemes.flowing_layer import _sum_error

    c = np.random.default_rng(2).dirichlet(np.ones(7), size=(40 * 30)).T.copy()
    c[:, 5] *= 1 + 3e-9
    assert _sum_error(c) == np.abs(c.sum(axis=0) - 1.0).max() > 1e-9
    c[2, 17] = np.nan
    assert np.isnan(_sum_error(c))


def test_a_column_is_guessed_by_the_polynomial_through_the_columns_before_it():
    """Against a closed form: two classes whose profiles along a graded row are polynomials
    in x (summing to 1). Through five columns a quartic is extrapolated to round-off
    (measured 2.2e-16) and a quintic is not (1.2e-3 off); the second column takes the first,
    the third the line through two; a guess below half the column before is raised to it
    and the cells rescaled to sum to 1."""
    from fipy_seg.schemes.flowing_layer import extrapolated_column

    x = np.cumsum(np.linspace(1.0, 2.0, 9))            # a graded row of centres
    t = x / x[-1]

    def columns(profile):
        return np.stack([np.stack([profile, 1 - profile])] * 3, axis=1)   # (2, 3, 9)

    quartic = columns(0.3 + 0.1 * t + 0.1 * t**2 - 0.05 * t**3 + 0.15 * t**4)
    assert np.abs(extrapolated_column(quartic, x, 8) - quartic[:, :, 8]).max() < 1e-14
    quintic = columns(0.3 + 0.1 * t + 0.2 * t**5)
    assert 1e-4 < np.abs(extrapolated_column(quintic, x, 8) - quintic[:, :, 8]).max() < 1e-2
    assert np.array_equal(extrapolated_column(quartic, x, 1), quartic[:, :, 0])
    line = columns(0.1 + 0.6 * t + 0.8 * t**2)
    straight = line[:, :, 1] + (line[:, :, 1] - line[:, :, 0]) * (x[2] - x[1]) / (x[1] - x[0])
    assert np.abs(extrapolated_column(line, x, 2) - straight).max() < 1e-15
    falling = columns(np.array([0.8, 0.4, 0.1] + [0.1] * 6))  # the parabola goes below 0
    guess = extrapolated_column(falling, x, 3)
    rising = np.polyval(np.polyfit(x[:3], falling[1, 0, :3], 2), x[3])
    expected = np.array([0.05, rising])                # half the column before, the parabola
    assert np.allclose(guess[:, 0], expected / expected.sum(), rtol=0, atol=1e-14)
    for i in (0, 9):                                   # no column before it / none there
        with pytest.raises(ValueError, match="1 <= i < 9"):
            extrapolated_column(quartic, x, i)


def _scheme(method="krylov", B=0.26, nx=24, nz=8):
    problem = HeapProblem(D5, F5, **FIGURE1_HEAP, nx=nx, nz=nz, grading="uniform",
                          method=method, B=B)
    return problem.scheme(1.0, 1e-10)


def _state(scheme):
    """A smooth state summing to 1, each class varying along and across the layer (no
    class drops fast enough between two columns for its outflow face to be repaired)."""
    x = np.linspace(0.0, 1.0, scheme.nx)
    z = np.linspace(0.0, 1.0, scheme.nz)[:, None]
    phase = np.arange(scheme.n)[:, None, None]
    c = F5[:, None, None] * (1 + 0.3 * np.sin(2 * np.pi * x + phase) * np.cos(np.pi * z + phase))
    c /= c.sum(axis=0)
    assert not np.any(scheme.g * (scheme.upstream(c) - c) > 0.5 * c)
    return c


@pytest.mark.parametrize("method", ["direct", "krylov"])
def test_a_stage_resolves_the_rate_it_is_asked_for(method):
    """A stage of a run to steady state (``rate`` > 0, newton.rate_scale) solves to |r| <=
    rate V in every cell as well as to its scaled tolerance. From a guess 1e-9 off the
    solution (a closed form here: rhs made from it), whose scaled residual 5.0e-11 is within
    the tolerance 1e-10 but whose |r| / V is 9.6e-10, the stage without ``rate`` returns the
    guess unchanged; with rate = 1e-12 it ends at |r| / V = 7.7e-16 (direct), 3.7e-14
    (Krylov), 2.5e-16 and 1.4e-14 from the solution."""
    s = _scheme(method)
    c, sigma = _state(s), 0.5
    rhs = s.residual(c, F5, sigma)                        # c solves R + sigma V c = rhs
    guess = c.copy()
    guess[0] += 1e-9 * c[0]
    guess[1] -= 1e-9 * c[0]
    assert np.array_equal(s.stage(F5, sigma, rhs, guess), guess)
    x = s.stage(F5, sigma, rhs, guess, rate=1e-12)
    assert np.abs(s.residual(x, F5, sigma, rhs) / s.volume).max() <= 1e-12
    assert np.abs(x - c).max() < 1e-13


def test_a_singular_column_is_named_on_both_factorisations():
    """A zero column of a band matrix: the compiled factorisation (5 subdiagonals) and
    LAPACK's (33) both name the first zero pivot's unknown and the layer's column."""
    from fipy_seg.linalg.newton import ConvergenceError
    from fipy_seg.schemes.flowing_layer import _Band

    for n in (3, 17):
        band = _Band(n, 4)
        bands = np.zeros((2, band.height, band.size))
        bands[:, band.kl + band.ku] = 1.0                # identity ...
        bands[1, band.kl + band.ku, 5] = 0.0             # ... but unknown 5 of the second
        with pytest.raises(ConvergenceError, match=r"zero pivot at unknown 5 of column 8\)"):
            band.factor(bands, first=7)


@pytest.mark.parametrize("coupled", [True, False])
def test_krylov_products_are_the_residuals_derivative(coupled):
    """J d against central differences of the residual, step 1e-6 (independent; their
    truncation and round-off about 1e-11 of max |J d|): measured 2.0e-11 of it (whole
    layer) and 1.7e-11 (one column, its upstream cells and inflow held)."""
    s = _scheme()
    c = _state(s)
    sigma = 50.0
    d = np.random.default_rng(3).normal(size=c.shape)
    if coupled:
        system = _KrylovColumns(s, s._products(c, s.upstream(c), slice(None), s.flux),
                                slice(None), sigma, coupled=True)

        def residual(x):
            return s.residual(x, F5, sigma)
        cols = slice(None)
    else:
        i = 9
        cols = slice(i, i + 1)
        c, d = c[..., cols], d[..., cols]
        up = inflow = _state(s)[..., i - 1:i]
        flux = s.flux.take((slice(None), cols))
        system = _KrylovColumns(s, s._products(c, up, cols, flux), cols, sigma, coupled=False)

        def residual(x):
            return s._residual(s._products(x, up, cols, flux), inflow, cols, flux, sigma)
    eps = 1e-6
    fd = (residual(c + eps * d) - residual(c - eps * d)) / (2 * eps)
    jd = system.matvec(d.ravel()).reshape(c.shape)
    np.testing.assert_allclose(jd, fd, rtol=0, atol=2e-10 * np.abs(fd).max())


def test_direct_column_band_is_the_residuals_derivative():
    """One column's band Jacobian (the direct path's, with a transient term) times d
    against central differences of that column's residual, step 1e-6, its upstream cells
    and inflow held (independent; truncation and round-off about 1e-11 of max |J d|):
    measured 2.3e-11 of it."""
    s = _scheme("direct")
    c, d = _state(s), np.random.default_rng(5).normal(size=(s.n, s.nz, s.nx))
    i, sigma = 9, 50.0
    cols = slice(i, i + 1)
    c, d = c[..., cols], d[..., cols]
    up = inflow = _state(s)[..., i - 1:i]
    flux = s.flux.take((slice(None), cols))

    def residual(x):
        return s._residual(s._products(x, up, cols, flux), inflow, cols, flux, sigma)
    band = s._blocks(s._products(c, up, cols, flux), cols, sigma, flux)[0]
    kl, ku, size = s._band.kl, s._band.ku, s._band.size
    dense = np.zeros((size, size))
    for r in range(size):
        for q in range(max(0, r - kl), min(size, r + ku + 1)):
            dense[r, q] = band[kl + ku + r - q, q]
    unknowns = d[..., 0].T.ravel()                 # class k of cell j is unknown j n + k
    jd = (dense @ unknowns).reshape(s.nz, s.n).T
    eps = 1e-6
    fd = ((residual(c + eps * d) - residual(c - eps * d)) / (2 * eps))[..., 0]
    np.testing.assert_allclose(jd, fd, rtol=0, atol=2e-10 * np.abs(fd).max())


def test_krylov_preconditioner_is_exact_without_percolation():
    """With B = 0 the classes do not interact, so the preconditioner (the mixture's sum
    first, then each class's operator, block forward substitution along the layer) is the
    exact inverse: J (M b) = b to round-off, measured 2.7e-16 of max |b| (one column:
    2.2e-16)."""
    s = _scheme(B=0.0)
    c = _state(s)
    b = np.random.default_rng(4).normal(size=c.shape)
    system = _KrylovColumns(s, s._products(c, s.upstream(c), slice(None), s.flux),
                            slice(None), 30.0, coupled=True)
    back = system.matvec(system.precondition(b.ravel()))
    np.testing.assert_allclose(back, b.ravel(), rtol=0, atol=3e-15 * np.abs(b).max())
    cols = slice(5, 6)
    flux = s.flux.take((slice(None), cols))
    column = _KrylovColumns(s, s._products(c[..., cols], c[..., 4:5], cols, flux), cols, 0.0,
                            coupled=False)
    back = column.matvec(column.precondition(b[..., cols].ravel()))
    np.testing.assert_allclose(back, b[..., cols].ravel(), rtol=0,
                               atol=3e-15 * np.abs(b).max())


def test_whole_layer_stage_equals_the_direct_stage():
    """An implicit stage R(c) + sigma V c = rhs by whole-layer Newton-Krylov against the
    direct path's exact Newton with band LU per column (the same discrete equations with
    the shared weight): measured 3.2e-12 apart (both to the stage tolerance 1e-10); the
    Krylov stage's classes sum to 1 to round-off, measured 6.7e-16 (the step's sum is
    made exact after GMRES)."""
    krylov, direct = _scheme("krylov"), _scheme("direct")
    y = _state(krylov)
    sigma = 20.0
    rhs = sigma * krylov.volume * y - krylov.residual(y, F5)
    report = MarchReport()
    a = krylov.stage(F5, sigma, rhs, y, report)
    b = direct.stage(F5, sigma, rhs, y)
    np.testing.assert_allclose(a, b, rtol=0, atol=3e-11)
    assert np.abs(a.sum(axis=0) - 1).max() < 5e-15
    assert report.gmres_iterations > 0


def test_newton_gives_up_when_no_step_lowers_the_residual():
    """A residual whose norm no step can lower (|x| + 1 from x = 0, steps of +1): the solve
    ends after the first line search (12 residuals: the first and eleven halvings) instead
    of running to max_iter (an implicit stage then has its time step retried shorter)."""
    calls = []

    def residual(x):
        calls.append(1)
        return np.abs(x) + 1.0

    with pytest.raises(ConvergenceError, match="stalled"):
        newton(residual, lambda x, r, err: np.ones_like(x), np.zeros(3), 1.0, 1e-10, 40, "test")
    assert len(calls) == 12


def test_newton_stops_where_the_caller_says_the_solve_has_settled():
    """x^2 = 2 from x0 = 1 (closed form): asked after each step, a ``settled`` that holds
    from the first step on ends the solve at x1 = (x0 + 2 / x0) / 2 = 1.5 with its residual
    0.25 far above rtol; never asked at x0 (no step taken yet), and not asked once the
    residual is within rtol (5 Newton steps without it: the fourth, 1.4142135623746899,
    leaves 4.5e-12)."""
    asked = []

    def settled(x, r):
        asked.append(float(x[0]))
        return True

    def residual(x):
        return x**2 - 2.0

    def step(x, r, err):
        return -r / (2 * x)

    x, it, err = newton(residual, step, np.ones(1), 1.0, 1e-12, 40, "test", settled=settled)
    assert (float(x[0]), it, err) == (1.5, 1, 0.25) and asked == [1.5]
    x, it, err = newton(residual, step, np.ones(1), 1.0, 1e-12, 40, "test",
                        settled=lambda x, r: False)
    assert it == 5 and x[0] == pytest.approx(np.sqrt(2), rel=1e-15)


@pytest.mark.parametrize("method", ["direct", "krylov"])
def test_a_settled_stage_returns_its_own_r_and_lies_within_its_tolerance(method):
    """``settled_stage`` on a stage whose solution is known (rhs made from it, a short step:
    sigma = 2000 1/s), from a guess 1e-2 off: it stops after one Newton step (the exact
    stage takes two), returns R at the state it returns (the scheme's own residual there:
    measured 0 apart on both paths), and lies well within its tolerances of the solution
    (RMS over atol + rtol |c| of the distance, measured 9.5e-5 direct and 6.8e-3 Krylov, of
    the 1 asked); with tolerances it cannot meet it is the exact stage."""
    s = _scheme(method)
    c, sigma = _state(s), 2000.0
    rhs = s.residual(c, F5, sigma)
    guess = c.copy()
    guess[0] += 1e-2 * c[0]
    guess[1] -= 1e-2 * c[0]
    report = MarchReport()
    x, R = s.settled_stage(F5, sigma, rhs, guess, (1e-8, 1e-5), report)
    assert report.iterations == 1
    np.testing.assert_allclose(R, s.residual(x, F5), rtol=0,
                               atol=1e-15 * np.abs(R).max())
    distance = np.sqrt(np.mean(((x - c) / (1e-8 + 1e-5 * np.abs(x))) ** 2))
    assert 1e-5 < distance < 0.05
    exact = MarchReport()
    y, R_y = s.settled_stage(F5, sigma, rhs, guess, (1e-20, 1e-20), exact)
    np.testing.assert_array_equal(y, s.stage(F5, sigma, rhs, guess))
    np.testing.assert_array_equal(R_y, rhs - sigma * s.volume * y)
    assert exact.iterations == 2
