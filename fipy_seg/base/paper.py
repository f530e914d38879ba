"""Reference parameters and values of the cases the package reproduces (SI units).

Schlick et al. (2016, J. Fluid Mech. 797), "A continuum approach for predicting segregation
in flowing polydisperse granular materials", and Fan et al. (2014, J. Fluid Mech. 741); the
physics and where each number comes from are in docs/model.md.
"""

from __future__ import annotations

FIGURE1_MIXTURE = dict(diameters=(1e-3, 2e-3, 3e-3), feed_fractions=(1 / 3, 1 / 3, 1 / 3))
"""Figure 1 mixture: glass 1, 2, 3 mm [m] in equal parts by volume."""

FIGURE1_HEAP = dict(L=0.467, delta=0.01, q=5.2e-4, D=1.4e-6)
"""Figure 1 bounded heap: W = L = 0.467 m, delta = 0.01 m, q = mdot / (rho_b T) = 11.7e-3 /
(1500 x 0.015) = 5.2e-4 m^2/s, D = 1.4e-6 m^2/s (with B = 0.26, k = 2.3, the defaults);
``heap.solve_steady(**FIGURE1_MIXTURE, **FIGURE1_HEAP)`` is the figure 1 heap."""

FIGURE1_FEED = dict(mdot=11.7e-3, gap=0.015, bulk_density=0.6 * 2500.0)
"""Figure 1 feed: mass rate [kg/s], gap T [m], bulk density rho_b [kg/m^3]."""

FAN2014_HEAPS = (
    dict(q=360e-6, L=0.49, delta=0.011, S=0.19e-3, D=0.8e-6),
    dict(q=1200e-6, L=0.43, delta=0.014, S=0.18e-3, D=2.83e-6),
)
"""Fan et al. (2014) bidisperse 1 mm / 2 mm heaps, 50:50 feed, S given directly [m]."""

FIGURE3_CHUTE = dict(sigma=0.3, a_min=0.5, a_max=2.0, Gamma=175.0, d0=2e-3, shear_rate=31.0,
                     delta=0.062, D=2.2e-5)
"""Figure 3 periodic chute: log-normal by volume truncated to 0.5 <= a/d0 <= 2 (d0 = 2 mm),
gammadot = 31 1/s, delta = 6.2 cm, D = 2.2e-5 m^2/s, so Gamma = 175."""

CONE = dict(R=0.5, r_feed=0.03, delta=0.01, Q=8.7e-4, D=1.4e-6)
"""The conical heap of the README, fed with :data:`FIGURE1_MIXTURE` (R, r_feed, delta [m],
Q [m^3/s], D [m^2/s]): near the wall its layer sees the figure 1 heap's numbers."""

TRIDISPERSE_CHUTE = dict(diameters=(1.0, 2.0, 3.0), fractions=(1 / 3, 1 / 3, 1 / 3),
                         Gamma=10.0, B=0.26)
"""The tridisperse steady chute of the reference table (a/d0 = 1, 2, 3, mass constraint)."""

TRIDISPERSE_TABLE = {
    0.00: (0.58619, 0.29780, 0.11601),
    0.25: (0.45340, 0.34698, 0.19962),
    0.50: (0.32149, 0.36088, 0.31764),
    0.75: (0.20821, 0.33111, 0.46068),
    1.00: (0.12406, 0.26890, 0.60704),
}
"""phi_i at zeta = z/delta + 1 (base 0, surface 1) for :data:`TRIDISPERSE_CHUTE`; two
independent solvers agree to 5 digits."""

TABLE1 = {
    "lognormal": (0.3, 3.3),     # exp(-/+ 3 sigma), sigma = 0.4
    "normal": (0.9, 5.1),        # mu -/+ 3 sigma, mu = 3, sigma = 0.7
    "uniform": (1.0, 5.0),
    "exponential": (0.1, 5.0),   # lambda = 1: 99.3 % of the mass
    "triangle": (1.0, 5.0),
    "gamma": (0.1, 8.0),         # k = 2, theta = 1: 99.5 % of the mass
}
"""The six size distributions of Table 1 (parameters: :data:`fipy_seg.physics.sizes.DISTRIBUTIONS`'
defaults, in units of d0 for the chute of figure 6, in mm for the cone_table1 case) and the
range each is truncated to. The paper does not state its truncation; a > 0 is needed for the
log size ratio of the percolation law."""

HEAP_LOGNORMAL = dict(median=2e-3, sigma=0.3, a_min=1e-3, a_max=4e-3, bins=50)
"""The figure-1 heap fed with the log-normal of figure 3 in mm: d0 = 2 mm, sigma = 0.3,
1-4 mm (a/d0 = 0.5-2), 50 bins [m]."""
