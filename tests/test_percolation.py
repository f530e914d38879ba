import numpy as np
import pytest

from fipy_seg.physics.percolation import (
    LogRatioLaw,
    PercolationWarning,
    TabulatedLaw,
    check_fit_range,
    check_monotonic,
    percolation_velocities,
    s_matrix,
)


def test_log_ratio_law_values():
    """Against the closed form B min(a_i, a_j) ln(a_i/a_j) (measured 0)."""
    law = LogRatioLaw(0.26)
    assert law(1.0, 2.0) == pytest.approx(0.26 * 1.0 * np.log(0.5), rel=1e-15, abs=0)
    assert law(3.0, 2.0) == pytest.approx(0.26 * 2.0 * np.log(1.5), rel=1e-15, abs=0)
    assert law(2.0, 2.0) == 0.0


def test_s_matrix_antisymmetric_and_velocities_cancel():
    rng = np.random.default_rng(1)
    a = np.sort(rng.uniform(0.5, 2.0, 12))
    s = s_matrix(a)
    np.testing.assert_array_equal(s, -s.T)
    c = rng.dirichlet(np.ones(12), size=7).T          # (n, points)
    w = percolation_velocities(s, c, shear=3.0)
    # conservation law (exact: S antisymmetric): round-off, measured 3.8e-17
    np.testing.assert_allclose((w * c).sum(axis=0), 0.0, atol=1e-15)
    # the largest class rises, the smallest sinks
    assert np.all(w[-1] > 0) and np.all(w[0] < 0)


def test_b_zero_gives_no_segregation():
    assert np.all(s_matrix([1.0, 2.0, 3.0], 0.0) == 0.0)


def test_tabulated_and_callable_laws_work_like_the_default():
    a = np.array([1.0, 2.0, 3.0])
    ref = s_matrix(a)
    np.testing.assert_array_equal(s_matrix(a, TabulatedLaw(a, ref)), ref)
    np.testing.assert_allclose(s_matrix(a, lambda x, y: 0.26 * np.minimum(x, y) * np.log(x / y)),
                               ref, rtol=1e-15, atol=0)               # measured 0
    with pytest.raises(ValueError, match="not in its table"):
        s_matrix([1.0, 2.5], TabulatedLaw(a, ref))


def test_bad_laws_are_rejected():
    with pytest.raises(ValueError, match="antisymmetric"):
        s_matrix([1.0, 2.0], lambda x, y: x + y)
    with pytest.raises(ValueError, match="antisymmetric"):
        TabulatedLaw([1.0, 2.0], [[0.0, 1.0], [1.0, 0.0]])
    with pytest.raises(ValueError, match="B must be"):
        LogRatioLaw(-1.0)
    with pytest.raises(ValueError, match="law must be"):
        s_matrix([1.0, 2.0], "strong")


def test_warnings_name_the_pairs():
    with pytest.warns(PercolationWarning, match=r"\(1, 4\)"):
        check_fit_range([1.0, 2.0, 4.0])
    a = np.linspace(0.5, 2.0, 20)
    with pytest.warns(PercolationWarning, match="non-monotonic"):
        check_monotonic(a, s_matrix(a))


def test_no_warning_inside_the_fit_range(recwarn):
    import warnings

    warnings.simplefilter("always")
    a = [1.0, 2.0, 3.0]
    check_fit_range(a)
    check_monotonic(a, s_matrix(a))      # ratio 3 > e, but no class lies in the anomaly
    assert not [w for w in recwarn if issubclass(w.category, PercolationWarning)]


def test_a_tabulated_law_is_fingerprinted_by_its_values():
    """A heap's record and checkpoint fingerprint hold the law's repr: two tables of equal
    values (built apart) give equal fingerprints and a record without a memory address, a
    table differing in one entry pair (1e-12 relative) another fingerprint; the law's
    arrays are read-only copies, so the values cannot change under a built problem. So do
    TrewhelaPressure's heaps, whose size-only law is such a table."""
    from fipy_seg import heap
    from fipy_seg.physics.closures import TrewhelaPressure

    a = np.array([1e-3, 2e-3, 3e-3])
    ref = s_matrix(a)
    other = ref.copy()
    other[0, 2], other[2, 0] = ref[0, 2] * (1 + 1e-12), -ref[0, 2] * (1 + 1e-12)
    geometry = dict(L=0.4, delta=0.01, q=5e-4, D=1.4e-6, nx=8, nz=4, grading="uniform")

    def problem(**closure) -> heap.HeapProblem:
        return heap.HeapProblem(a, [1 / 3] * 3, **geometry, **closure)

    first, twin = (problem(law=TabulatedLaw(a.copy(), ref.copy())) for _ in range(2))
    assert first.fingerprint() == twin.fingerprint()
    assert " at 0x" not in first.record["law"] + first.record["segregation"]
    assert problem(law=TabulatedLaw(a, other)).fingerprint() != first.fingerprint()
    law = TabulatedLaw(a, ref)
    with pytest.raises(ValueError, match="read-only"):
        law.table[0, 1] = 0.0
    trewhela = [problem(segregation=TrewhelaPressure(2500.0)) for _ in range(2)]
    assert trewhela[0].record["law"].startswith("TabulatedLaw(diameters=[0.001, 0.002, 0.003]")
    assert trewhela[0].fingerprint() == trewhela[1].fingerprint()
