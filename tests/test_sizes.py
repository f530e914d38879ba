import numpy as np
import pytest
from scipy import integrate

from fipy_seg.base.checks import fractions as check_fractions
from fipy_seg.physics.sizes import (
    DISTRIBUTIONS,
    TabulatedDistribution,
    bin_distribution,
    discrete,
    distribution,
)


@pytest.mark.parametrize("name", sorted(DISTRIBUTIONS))
def test_table1_density_and_cdf_agree(name):
    """The bins use the cdf; the figures plot the pdf: they must describe the same f(a). The
    pdf integrated by scipy's quad against the cdf (independent formulas): measured 2.2e-16
    at most; [0, 40] holds all the mass but 9.1e-6 (normal: its tail below 0), 0 otherwise."""
    dist = distribution(name)
    total, _ = integrate.quad(lambda x: float(dist.pdf(x)), 0, 40, limit=200, points=[1, 3, 5])
    assert total == pytest.approx(float(dist.cdf(40) - dist.cdf(0)), rel=0, abs=1e-13)
    assert float(dist.cdf(40) - dist.cdf(0)) > 1 - 5e-5


def test_bin_fractions_are_exact_integrals_renormalised():
    """Bin fractions against the pdf integrated by quad over each bin (independent):
    measured 1e-14 relative; midpoints exact."""
    dist = distribution("lognormal", sigma=0.3)
    c = bin_distribution(dist, 10, 0.5, 2.0)
    mass = np.array([integrate.quad(lambda x: float(dist.pdf(x)), lo, hi)[0]
                     for lo, hi in zip(c.edges[:-1], c.edges[1:])])
    np.testing.assert_allclose(c.fractions, mass / mass.sum(), rtol=1e-13)   # measured 1e-14
    np.testing.assert_allclose(c.diameters, 0.5 * (c.edges[1:] + c.edges[:-1]),
                               rtol=1e-14)                                 # measured 0
    assert c.fractions.sum() == pytest.approx(1.0, abs=1e-15)


def test_diameter_rules_and_log_spacing():
    """Closed forms: log-spaced edges, geometric means, and for a uniform density the mean
    diameter of each bin is its midpoint and every bin holds 1/4 (all round-off: measured
    4e-16 relative at most)."""
    dist = distribution("uniform", low=1.0, high=5.0)
    c = bin_distribution(dist, 4, 1.0, 5.0, spacing="log", diameter="geometric")
    np.testing.assert_allclose(np.diff(np.log(c.edges)), np.log(5.0) / 4, rtol=1e-14)
    np.testing.assert_allclose(c.diameters, np.sqrt(c.edges[1:] * c.edges[:-1]), rtol=1e-14)
    m = bin_distribution(dist, 4, 1.0, 5.0, diameter="mean")
    np.testing.assert_allclose(m.diameters, [1.5, 2.5, 3.5, 4.5], rtol=1e-14)  # measured 0
    np.testing.assert_allclose(m.fractions, 0.25, rtol=1e-14)                  # measured 0


def test_tabulated_sieve_data_from_arrays_and_csv(tmp_path):
    edges = [0.5, 1.0, 2.0, 4.0]
    frac = [0.2, 0.5, 0.3]
    tab = TabulatedDistribution(edges, frac)
    c = bin_distribution(tab, [0.5, 1.0, 1.5, 2.0, 4.0], None, None)
    # closed form (linear cdf inside a sieve bin): measured 2.2e-16 relative
    np.testing.assert_allclose(c.fractions, [0.2, 0.25, 0.25, 0.3], rtol=1e-14)
    path = tmp_path / "sieve.csv"
    path.write_text("size_low,size_high,fraction\n0.5,1.0,0.2\n1.0,2.0,0.5\n2.0,4.0,0.3\n")
    again = TabulatedDistribution.from_csv(path)
    np.testing.assert_array_equal(again.cdf([0.75, 3.0]), tab.cdf([0.75, 3.0]))


def test_fraction_checks():
    with pytest.warns(UserWarning, match="renormalised"):
        f = check_fractions("fractions", [0.5, 0.5 + 1e-8])
    assert f.sum() == pytest.approx(1.0, abs=1e-15)                  # measured 2.2e-16
    with pytest.raises(ValueError, match="fractions must sum to 1"):
        check_fractions("fractions", [0.5, 0.6])
    with pytest.raises(ValueError, match="fractions must be >= 0"):
        check_fractions("fractions", [1.5, -0.5])
    with pytest.raises(ValueError, match="fractions must be finite"):
        check_fractions("fractions", [np.nan, 1.0])


@pytest.mark.parametrize("diameters, match", [
    ([1.0], "at least 2"), ([1.0, -2.0], "> 0"), ([1.0, np.inf], "finite"),
    ([1.0, 1.0], "distinct")])
def test_bad_diameters(diameters, match):
    with pytest.raises(ValueError, match=match):
        discrete(diameters, np.ones(len(diameters)) / len(diameters))


def test_bad_distribution_requests():
    with pytest.raises(ValueError, match="unknown distribution 'weibull'"):
        distribution("weibull")
    with pytest.raises(ValueError, match="bins must be an integer >= 2"):
        bin_distribution(distribution("normal"), 1, 1.0, 5.0)
    with pytest.raises(ValueError, match="a_max must exceed a_min"):
        bin_distribution(distribution("normal"), 5, 3.0, 2.0)
    with pytest.raises(ValueError, match="a_min must be a finite number > 0"):
        bin_distribution(distribution("normal"), 5, 0.0, 2.0)
    with pytest.raises(ValueError, match="spacing"):
        bin_distribution(distribution("normal"), 5, 1.0, 2.0, spacing="cubic")
    with pytest.raises(ValueError, match="no mass"):
        bin_distribution(distribution("uniform"), 5, 6.0, 7.0)


def test_quantiles_of_a_binned_uniform_distribution_are_exact():
    """Uniform on [1, 5] in 4 bins: the cumulative volume is linear, d_p = 1 + 4 p."""
    classes = bin_distribution(distribution("uniform", low=1.0, high=5.0), 4, 1.0, 5.0)
    phi = np.repeat(classes.fractions[:, None], 3, axis=1)
    for p in (0.1, 0.5, 0.9, 0.37):
        np.testing.assert_allclose(classes.quantile(phi, p), 1 + 4 * p, rtol=1e-13)  # measured 0


def test_quantiles_of_a_fine_lognormal_approach_the_truncated_distribution():
    """Log-normal (median 2, sigma 0.3) truncated to [1, 4], 400 bins: d10, d50, d90 against
    scipy's truncated quantiles (independent), to the bins' linear interpolation (measured
    8.7e-6 relative at d10, less above)."""
    from scipy import stats

    dist = stats.lognorm(s=0.3, scale=2.0)
    classes = bin_distribution(dist, 400, 1.0, 4.0)
    lo, hi = dist.cdf(1.0), dist.cdf(4.0)
    # relative errors measured 8.7e-6, 1.6e-6, 5.5e-7
    for p, rel in ((0.1, 2e-5), (0.5, 1e-5), (0.9, 5e-6)):
        exact = dist.ppf(lo + p * (hi - lo))
        assert classes.quantile(classes.fractions, p) == pytest.approx(exact, rel=rel, abs=0)


def test_quantiles_and_sauter_of_a_discrete_mixture():
    classes = discrete([3.0, 1.0, 2.0], [0.45, 0.05, 0.5])
    assert classes.quantile(classes.fractions, 0.1) == 2.0     # cumulative 0.05, 0.55, 1
    assert classes.quantile(classes.fractions, 0.5) == 2.0
    assert classes.quantile(classes.fractions, 0.9) == 3.0
    assert classes.sauter(np.array([0.0, 0.5, 0.5])) == pytest.approx(1 / (0.5 + 0.25),
                                                                      rel=1e-14, abs=0)  # 0
    with pytest.raises(ValueError, match="p must lie strictly between 0 and 1"):
        classes.quantile(classes.fractions, 1.0)
