"""Antisymmetric, exponentially fitted discretisation of the percolation flux on faces.

On a face whose normal is the z direction, between a lower cell L and an upper cell U, the
percolation flux of class i (paper eq. 2.4 times c_i) is split into pair fluxes

    G_ij = gammadot_f S_ij  phi_i^(ij) phi_j^(ji),        J_i = sum_j G_ij      [m/s]

where the rising member of the pair is taken with weight w from below and 1 - w from above,
and the sinking member the other way round. G_ji = -G_ij exactly, so sum_i J_i = 0 on every
face: the mixture constraint sum_i c_i = 1 holds to round-off, whatever the grid.

The weight is the Scharfetter-Gummel (exponential fitting) weight of the pair's Peclet number
P_ij = gammadot_f |S_ij| h_f / D:

    w(P) = 1 / (1 - exp(-P)) - 1 / P  = 1/2 + (coth(P/2) - 2/P) / 2,

which is 1/2 + P/12 + O(P^3) for small P (second order across the layer) and tends to 1
(upwind, bounded) for large P. ``fitted=False`` gives plain pair-by-pair upwinding (w = 1,
first order).

Algebraically J_i = phi_i,L A_L,i + phi_i,U A_U,i with coefficients that depend on the other
classes only, so each class's equation is linear in its own concentration given the others:
the form a FiPy convection and diffusion term can carry (see :mod:`fipy_seg.backends.fipy.terms`).

Plain numpy, with numba for the face loops (the log-ratio flux and its product, the pair
sums and Jacobian, the shared-weight species flux's state and Jacobian): this module never
imports FiPy.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
from numba import njit
from numpy.typing import NDArray


def fitted_weight(peclet: NDArray) -> NDArray:
    """Exponential-fitting weight w(P) = 1/(1 - e^-P) - 1/P for P >= 0 (w(0) = 1/2,
    w(inf) = 1)."""
    p = np.asarray(peclet, dtype=float)
    small = p < 1e-3
    ps = np.where(small, 1.0, p)
    pt = np.where(small, p, 0.0)        # the series only where used (inf - inf elsewhere)
    # -expm1(-P) = 1 - e^-P without cancellation; the series covers P -> 0.
    big = 1.0 / -np.expm1(-ps) - 1.0 / ps
    return np.where(small, 0.5 + pt / 12.0 - pt**3 / 720.0, big)


def shared_weight(s_max: float, shear: NDArray, spacing: NDArray,
                  diffusivity: float | NDArray, velocity: NDArray | float = 0.0) -> NDArray:
    """One fitted weight per face for every pair and the mean flow through it:
    w(P_f) with P_f = (gammadot_f max|S_ij| + |v_f|) h_f / D_f.

    ``shear`` is what multiplies S in the face's pair fluxes: the shear rate [1/s], times
    the segregation closure's factor b_f where S varies along the layer (S_f = b_f S), so
    that P_f holds the face's own largest percolation velocity scale. D_f >= 0 per face
    (a number or an array): where it is 0 the weight is 1 (upwind; P = inf), or 1/2 where
    nothing moves either (P = 0: every coefficient of the face vanishes).

    With this weight the downwind coefficient of every class on a face is at most
    (1 - w) (gammadot max|S| + |v|) = (D/h) P (1 - w(P)) < D/h, which the diffusion
    outweighs: each class's linearised operator is an M-matrix, so concentrations stay in
    [0, 1] for any Peclet number (docs/numerics.md).
    """
    carried = ((np.asarray(shear, float) * s_max + np.abs(np.asarray(velocity, float)))
               * np.asarray(spacing, float))
    d = np.asarray(diffusivity, float)
    peclet = np.divide(carried, d, out=np.where(carried > 0, np.inf, 0.0), where=d > 0)
    return fitted_weight(peclet)


class PairFlux:
    """Percolation flux through a set of z-faces, for all classes at once.

    Parameters
    ----------
    s : ndarray, shape (n, n)
        Antisymmetric S matrix [m] (or dimensionless).
    shear : ndarray, shape (F,) or any face shape
        Shear rate gammadot at each face [1/s] (or dimensionless, e.g. Gamma times the
        profile's shear factor), times the segregation closure's factor b_f on the face
        where S varies along a layer (the flux then carries S_f = b_f S). Concentration
        arrays then have shape (n, *face shape).
    spacing : ndarray, shape (F,)
        Distance between the centres of the two cells of each face [m].
    diffusivity : float or ndarray, shape (F,)
        D at each face [m^2/s]; sets the pair Peclet numbers of the fitted weights.
    fitted : bool
        Exponentially fitted weights (second order) or pair-by-pair upwinding (first order).
    weight : ndarray, shape (F,), optional
        One weight per face shared by every pair (:func:`shared_weight`) instead of one per
        pair; overrides ``fitted``.
    """

    def __init__(self, s: NDArray, shear: NDArray, spacing: NDArray,
                 diffusivity: float | NDArray, fitted: bool = True,
                 weight: NDArray | None = None) -> None:
        s = np.asarray(s, dtype=float)
        shear = np.asarray(shear, dtype=float)
        s_full = s.reshape(s.shape + (1,) * shear.ndim)
        m = s_full * shear
        if weight is not None:
            w = np.broadcast_to(np.asarray(weight, float), m.shape)
        elif fitted:
            peclet = _peclet(np.abs(m), spacing, diffusivity)
            w = fitted_weight(peclet)
        else:
            w = np.ones_like(m)
        # alpha_ij: weight of class i's lower-cell value in the pair (i, j).
        alpha = np.where(s_full > 0, w, 1.0 - w)
        self.n = n = s.shape[0]
        # the pair products k1 = m alpha (1 - alpha), k2 = m alpha^2, k3 = m (1 - alpha)^2 of
        # the coefficients (:func:`pair_coefficients`), the face axes flat: the compiled
        # sums read them without a copy
        self.face_shape = m.shape[2:]
        self.k = np.array((m * alpha * (1.0 - alpha), m * alpha**2, m * (1.0 - alpha) ** 2)
                          ).reshape(3, n, n, -1)

    def coefficients(self, lower: NDArray, upper: NDArray) -> tuple[NDArray, NDArray]:
        """Coefficients (A_L, A_U), shape (n, F), with J_i = lower_i A_L,i + upper_i A_U,i.

        ``lower`` and ``upper`` (shape (n, F)) are the concentrations in the cells below and
        above each face. A_L,i and A_U,i depend on the other classes only (S_ii = 0).
        """
        a = pair_coefficients(self.k, lower, upper)
        return a[0], a[1]

    def flux(self, lower: NDArray, upper: NDArray) -> NDArray:
        """Percolation flux J_i through each face, shape (n, F), positive upwards."""
        a_lower, a_upper = self.coefficients(lower, upper)
        return lower * a_lower + upper * a_upper

    def jacobian(self, lower: NDArray, upper: NDArray,
                 coefficients: tuple[NDArray, NDArray] | None = None
                 ) -> tuple[NDArray, NDArray]:
        """Derivatives dJ_i/d lower_j and dJ_i/d upper_j, each shape (n, n, F);
        ``coefficients``: (A_L, A_U) at (lower, upper) if already computed."""
        d = pair_jacobian(self.k, lower, upper, coefficients or self.coefficients(lower, upper))
        return d[0], d[1]

    def jvp(self, lower: NDArray, upper: NDArray, d_lower: NDArray, d_upper: NDArray
            ) -> NDArray:
        """Directional derivative of the flux for changes d_lower, d_upper."""
        return self.linearize(lower, upper)[0](d_lower, d_upper)

    def linearize(self, lower: NDArray, upper: NDArray
                  ) -> tuple[Callable[[NDArray, NDArray], NDArray], NDArray, NDArray]:
        """The Jacobian-vector product at (lower, upper) as a function of (d_lower, d_upper),
        and the coefficients (A_L, A_U) of :meth:`coefficients` it uses."""
        a_lower, a_upper = self.coefficients(lower, upper)

        def jvp(d_lower: NDArray, d_upper: NDArray) -> NDArray:
            b_lower, b_upper = self.coefficients(d_lower, d_upper)
            return d_lower * a_lower + d_upper * a_upper + lower * b_lower + upper * b_upper
        return jvp, a_lower, a_upper

    def take(self, index) -> "PairFlux":
        """The flux on a subset of the faces: ``index`` applies to the face axes."""
        out = object.__new__(PairFlux)
        out.n = self.n
        k = self.k.reshape((3, self.n, self.n) + self.face_shape)[(slice(None),) * 3 + index]
        out.face_shape = k.shape[3:]
        out.k = np.ascontiguousarray(k).reshape(3, self.n, self.n, -1)
        return out


def pair_coefficients(k: NDArray, lower: NDArray, upper: NDArray) -> NDArray:
    """(A_L, A_U) (2, n, F...) of the pair products k = (k1, k2, k3), one array (3, n, n,
    F...) (the face axes may be flat), at concentrations (lower, upper) (n, F...):
    A_L,i = sum_j k1_ij lower_j + k2_ij upper_j, A_U,i = sum_j k3_ij lower_j + k1_ij
    upper_j. One compiled pass (:func:`_pair_sums`): for one column of a few classes the
    four einsums it replaces cost 20 us of calls."""
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    n = lower.shape[0]
    out = np.empty((2,) + lower.shape)
    _pair_sums(np.asarray(k, float).reshape(3, n, n, -1), lower.reshape(n, -1),
               upper.reshape(n, -1), out.reshape(2, n, -1))
    return out


def pair_jacobian(k: NDArray, lower: NDArray, upper: NDArray,
                  coefficients: tuple[NDArray, NDArray] | NDArray) -> NDArray:
    """(dJ/d lower, dJ/d upper) (2, n, n, F...) of the pair products k (3, n, n, F) at
    (lower, upper) (n, F...) whose coefficients are (A_L, A_U): dJ_i/dlower_j = lower_i
    k1_ij + upper_i k3_ij + delta_ij A_L,i, dJ_i/dupper_j = lower_i k2_ij + upper_i k1_ij
    + delta_ij A_U,i (S held: its own dependence on c is the caller's). One compiled pass
    (:func:`_pair_jacobian`)."""
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    n, shape = lower.shape[0], lower.shape
    a_lower, a_upper = (np.asarray(a, float).reshape(n, -1) for a in coefficients)
    d = np.empty((2, n, n) + shape[1:])
    _pair_jacobian(np.asarray(k, float).reshape(3, n, n, -1), lower.reshape(n, -1),
                   upper.reshape(n, -1), a_lower, a_upper, d.reshape(2, n, n, -1))
    return d


@njit(cache=True)
def _pair_sums(k, lower, upper, out):
    """:func:`pair_coefficients` on arrays k (3, n, n, F) and (n, F), into ``out`` (2, n, F);
    each of the four sums over j in order, as numpy's einsum adds them."""
    n, faces = lower.shape
    for i in range(n):
        for f in range(faces):
            s1 = s2 = s3 = s4 = 0.0
            for j in range(n):
                s1 += k[0, i, j, f] * lower[j, f]
                s2 += k[1, i, j, f] * upper[j, f]
                s3 += k[2, i, j, f] * lower[j, f]
                s4 += k[0, i, j, f] * upper[j, f]
            out[0, i, f] = s1 + s2
            out[1, i, f] = s3 + s4


@njit(cache=True)
def _pair_jacobian(k, lower, upper, a_lower, a_upper, out):
    """:meth:`PairFlux.jacobian` on arrays k (3, n, n, F) and (n, F), into ``out``
    (2, n, n, F): dJ_i/dlower_j = lower_i k1_ij + upper_i k3_ij, dJ_i/dupper_j = lower_i
    k2_ij + upper_i k1_ij, with A_L,i and A_U,i added on the diagonal."""
    n, faces = lower.shape
    for i in range(n):
        for j in range(n):
            for f in range(faces):
                out[0, i, j, f] = lower[i, f] * k[0, i, j, f] + upper[i, f] * k[2, i, j, f]
                out[1, i, j, f] = lower[i, f] * k[1, i, j, f] + upper[i, f] * k[0, i, j, f]
        for f in range(faces):
            out[0, i, i, f] += a_lower[i, f]
            out[1, i, i, f] += a_upper[i, f]


def _peclet(carried: NDArray, spacing: NDArray, diffusivity: float | NDArray) -> NDArray:
    """carried (h / D) per face (and pair): infinite where D = 0 and something is carried,
    0 where nothing is (never 0 / 0, which a vanishing D would give)."""
    h = np.asarray(spacing, float)
    d = np.asarray(diffusivity, float)
    shape = np.broadcast_shapes(h.shape, d.shape)
    ratio = np.divide(np.broadcast_to(h, shape), np.broadcast_to(d, shape),
                      out=np.full(shape, np.inf), where=np.broadcast_to(d, shape) > 0)
    with np.errstate(invalid="ignore"):
        peclet = carried * ratio
    return np.where(carried > 0, peclet, 0.0)


class ConcentrationLaw(Protocol):
    """An S matrix linear in the concentrations (:class:`fipy_seg.physics.species.SizeDensityLaw`):
    S_ij(c) = s0_ij + s1_ij c_small(ij), each part antisymmetric."""

    small: NDArray

    @property
    def s_parts(self) -> tuple[NDArray, NDArray]: ...

    @property
    def s_bound(self) -> NDArray: ...


def s_bound(s: NDArray | ConcentrationLaw) -> NDArray:
    """max |S_ij| (n, n) of a constant S matrix, or over 0 <= c <= 1 of a concentration law."""
    return np.abs(s) if isinstance(s, np.ndarray) else np.asarray(s.s_bound, float)


def pair_flux(s: NDArray | ConcentrationLaw, shear: NDArray, spacing: NDArray,
              diffusivity: float | NDArray, fitted: bool = True,
              weight: NDArray | None = None) -> "PairFlux | ConcentrationPairFlux":
    """The pair flux of a constant S matrix (:class:`PairFlux`) or of an S linear in the
    concentrations (:class:`ConcentrationPairFlux`); arguments as for :class:`PairFlux`."""
    if isinstance(s, np.ndarray):
        return PairFlux(s, shear, spacing, diffusivity, fitted=fitted, weight=weight)
    if weight is not None:
        return SharedWeightConcentrationFlux(s, shear, weight)
    return ConcentrationPairFlux(s, shear, spacing, diffusivity, fitted=fitted)


class ConcentrationPairFlux:
    """:class:`PairFlux` for an S matrix that depends on the concentrations on the face.

    S_ij is evaluated at the face's mean concentration of the pair's smaller species,
    S_ij,f = s0_ij + s1_ij (c_L + c_U)_small / 2, so G_ji = -G_ij still holds exactly. Where
    S_ij changes sign (the pair's segregation reverses with the concentration, Duan et al.
    2021) the rising member changes too: with m = gammadot_f S_ij,f split into its positive
    and negative parts,

        G_ij = m+ P_ij(w) + m- P_ij(1 - w),
        P_ij(alpha) = [alpha c_i,L + (1 - alpha) c_i,U] [(1 - alpha) c_j,L + alpha c_j,U],

    continuous in c (both parts vanish where m = 0), and bounded like :class:`PairFlux`: the
    weight w of each pair comes from its largest Peclet number over 0 <= c <= 1,
    gammadot_f max|S_ij| h_f / D (:class:`SharedWeightConcentrationFlux`: the face's
    shared weight), so the downwind coefficient stays below D/h whatever the
    concentrations. :meth:`jacobian` and :meth:`linearize` are exact, including dS/dc;
    away from m = 0 the flux is smooth.

    Parameters
    ----------
    law : ConcentrationLaw
        (s0, s1) and the pairs' smaller species.
    shear, spacing, diffusivity, fitted
        As for :class:`PairFlux`.
    """

    def __init__(self, law: ConcentrationLaw, shear: NDArray, spacing: NDArray,
                 diffusivity: float | NDArray, fitted: bool = True) -> None:
        shear = self._pairs(law, shear)
        bound = s_bound(law).reshape((self.n, self.n) + (1,) * shear.ndim) * np.abs(shear)
        if fitted:
            w = fitted_weight(_peclet(bound, spacing, diffusivity))
        else:
            w = np.ones((self.n, self.n) + shear.shape)
        self._weights(w)

    def _pairs(self, law: ConcentrationLaw, shear: NDArray) -> NDArray:
        """The pairs' smaller species and ``_s`` (4, n, n, 1...): s0, the slope h = s1 / 2
        of S in the sum c_L + c_U of the pair's smaller species, and h where that species is
        the pair's first member (else 0) and where it is the second; returns the shear as
        an array."""
        s0, s1 = (np.asarray(x, float) for x in law.s_parts)
        self.shear = np.asarray(shear, dtype=float)
        self.n = s0.shape[0]
        self.small = np.asarray(law.small)
        own = self.small == np.arange(self.n)[:, None]
        half = 0.5 * s1
        # the split slope puts dG_ij/dc_small(ij) in its column of the Jacobian by products,
        # not by gathers
        self._s = np.array((s0, half, np.where(own, half, 0.0), np.where(own, 0.0, half))
                           ).reshape((4, self.n, self.n) + (1,) * self.shear.ndim)
        self._m: NDArray | None = None
        return self.shear

    def _terms(self) -> NDArray:
        """gammadot (s0, h, h own, h other) on the faces (4, n, n, F), made on first use: a
        layer's flux may only ever be cut into columns (:meth:`take`). C-ordered: a column's
        shear is a strided slice of the layer's, and the compiled face loops read this flat."""
        if self._m is None:
            self._m = np.ascontiguousarray(self._s * self.shear)
        return self._m

    def _weights(self, w: NDArray) -> None:
        """``_w`` (5, n, n, F): the weights w, 1 - w and the products of them that the
        coefficients take, w (1 - w) (= alpha (1 - alpha) whichever member rises), w^2 and
        (1 - w)^2."""
        self._w = np.array((w, 1.0 - w, w * (1.0 - w), w**2, (1.0 - w) ** 2))
        self._last: dict[str, Any] | None = None

    def _state(self, lower: NDArray, upper: NDArray,
               coefficients: tuple[NDArray, NDArray] | None = None) -> dict[str, Any]:
        """The face state at concentrations (lower, upper) (:meth:`_face_state`), with its
        coefficients (A_L, A_U) as "a". The last state is kept: a Newton step asks for it
        twice (residual, then Jacobian); ``coefficients`` that are its "a" identify it
        without comparing the concentrations."""
        last = self._last
        if last is not None and coefficients is not None and coefficients[0] is last["a"][0]:
            return last
        sides = np.array((lower, upper), dtype=float)   # a copy: the caller's may change
        # the same bits give the same state; comparing them is a fraction of array_equal's cost
        key = sides.shape, sides.tobytes()
        if last is not None and key == last["key"]:
            return last
        state = self._face_state(sides)
        state["key"] = key
        # handed out by coefficients() and linearize(): read-only, so that a caller writing
        # into them cannot change a later call's
        a = state["coefficients"]
        a.setflags(write=False)
        state["a"] = a[0], a[1]
        self._last = state
        return state

    def _face_state(self, sides: NDArray) -> dict[str, Any]:
        """On the faces for concentrations ``sides`` = (lower, upper), (2, n, F): where m =
        gammadot_f S_ij,f > 0, the pair products (k1, k2, k3), the coefficients (A_L, A_U)
        (2, n, F), and a place for the slope terms (made on first use)."""
        lower, upper = sides
        terms = self._terms()
        m = terms[0] + terms[1] * (lower + upper).take(self.small, axis=0)
        rising = m > 0
        _, _, w_w1, w2, w12 = self._w
        k = np.array((m * w_w1, m * np.where(rising, w2, w12), m * np.where(rising, w12, w2)))
        return {"sides": sides, "rising": rising, "k": k,
                "coefficients": pair_coefficients(k, lower, upper), "e": None}

    def coefficients(self, lower: NDArray, upper: NDArray) -> tuple[NDArray, NDArray]:
        """(A_L, A_U), shape (n, F), with J_i = lower_i A_L,i + upper_i A_U,i, S at (lower,
        upper) (for a Picard step or a preconditioner: A depends on c_i through S);
        read-only."""
        return self._state(lower, upper)["a"]

    def flux(self, lower: NDArray, upper: NDArray) -> NDArray:
        """Percolation flux J_i through each face, shape (n, F), positive upwards."""
        a_lower, a_upper = self.coefficients(lower, upper)
        return lower * a_lower + upper * a_upper

    def _slope_terms(self, state: dict[str, Any]) -> tuple[NDArray, NDArray]:
        """E_ij = dG_ij / dc_small(ij) on either side of the face, half of gammadot s1_ij
        times the pair's product P_ij(alpha), as :meth:`_split_slope` gives them."""
        if state["e"] is None:
            lower, upper = state["sides"]
            alpha = np.where(state["rising"], self._w[0], self._w[1])
            one = 1.0 - alpha
            rising = alpha * lower[:, None] + one * upper[:, None]       # member i
            other = one * lower[None, :] + alpha * upper[None, :]        # member j
            state["e"] = self._split_slope(rising * other)
        return state["e"]

    def _split_slope(self, products: NDArray) -> tuple[NDArray, NDArray]:
        """The slope terms E_ij = gammadot h_ij ``products``_ij by their column small(ij) of
        the Jacobian: where that is j, in place (n, n, F); where it is i, summed over j
        onto the diagonal (n, F)."""
        terms = self._terms()
        return terms[3] * products, np.einsum("ij...,ij...->i...", terms[2], products)

    def jacobian(self, lower: NDArray, upper: NDArray,
                 coefficients: tuple[NDArray, NDArray] | None = None
                 ) -> tuple[NDArray, NDArray]:
        """Exact dJ_i/d lower_j and dJ_i/d upper_j, each shape (n, n, F).

        Every product, the coefficients (A_L, A_U) among them, comes from the face state at
        (lower, upper): the cached one if it is the last, else made anew. ``coefficients``
        (:class:`PairFlux`'s argument), if given, must be (A_L, A_U) at (lower, upper); their
        values are not used, but when they are the arrays this flux handed out for its last
        state they identify that state without comparing the concentrations.
        """
        d = self._jacobian(self._state(lower, upper, coefficients))
        return d[0], d[1]

    def _jacobian(self, state: dict[str, Any]) -> NDArray:
        """(dJ/d lower, dJ/d upper) (2, n, n, F) of a face state: the pair products'
        derivatives with each class's own coefficients on the diagonal
        (:meth:`_pair_derivatives`), and the slope terms E_ij in column small(ij), on both
        sides of the face."""
        d = self._pair_derivatives(state)
        in_place, on_diagonal = self._slope_terms(state)
        d += in_place
        np.einsum("tii...->ti...", d)[...] += on_diagonal                # the diagonal of d
        return d

    def _pair_derivatives(self, state: dict[str, Any]) -> NDArray:
        """The derivatives of the pair products (S held), (2, n, n, F), with each class's
        coefficients (A_L, A_U) on the diagonal (:func:`pair_jacobian`)."""
        return pair_jacobian(state["k"], *state["sides"], state["coefficients"])

    def jvp(self, lower: NDArray, upper: NDArray, d_lower: NDArray, d_upper: NDArray
            ) -> NDArray:
        """Directional derivative of the flux for changes d_lower, d_upper."""
        return self.linearize(lower, upper)[0](d_lower, d_upper)

    def linearize(self, lower: NDArray, upper: NDArray
                  ) -> tuple[Callable[[NDArray, NDArray], NDArray], NDArray, NDArray]:
        """The exact Jacobian-vector product at (lower, upper) as a function of (d_lower,
        d_upper), and the coefficients (A_L, A_U) of :meth:`coefficients`."""
        state = self._state(lower, upper)
        jacobian: list[NDArray] = []    # made on the first product, used by every one

        def jvp(d_lower: NDArray, d_upper: NDArray) -> NDArray:
            if not jacobian:
                jacobian.append(self._jacobian(state))
            return np.einsum("tij...,tj...->i...", jacobian[0], np.array((d_lower, d_upper)))
        return jvp, *state["a"]

    def take(self, index) -> "ConcentrationPairFlux":
        """The flux on a subset of the faces: ``index`` applies to the face axes."""
        out = object.__new__(type(self))
        out.__dict__.update(self.__dict__)
        out.shear, out._m, out._last = self.shear[index], None, None
        pairs = self._w.ndim - self.shear.ndim          # the weights' axes before the faces'
        # contiguous: a column's products run several times faster than on strided views
        out._w = np.ascontiguousarray(self._w[(slice(None),) * pairs + index])
        return out


class SharedWeightConcentrationFlux(ConcentrationPairFlux):
    """:class:`ConcentrationPairFlux` with one weight w_f per face shared by every pair
    (:func:`shared_weight` of the largest S over 0 <= c <= 1): the same fluxes, with
    the rising and sinking members' face values shared by every pair,

        p = w c_L + (1 - w) c_U,   q = (1 - w) c_L + w c_U,
        J_i = p_i X_i + q_i Y_i,   X_i = sum_j m+_ij q_j,   Y_i = sum_j m-_ij p_j,

    so that no product of the weights with S is formed per pair (two matrix-vector
    products per face, as :class:`PairFlux` takes four).

    Parameters
    ----------
    law : ConcentrationLaw
    shear : ndarray, face shape
        As for :class:`PairFlux`.
    weight : ndarray, face shape
        The weight of each face.
    """

    def __init__(self, law: ConcentrationLaw, shear: NDArray, weight: NDArray) -> None:
        shear = self._pairs(law, shear)
        self._weights(np.broadcast_to(np.asarray(weight, float), shear.shape))

    def _weights(self, w: NDArray) -> None:
        """``_w`` (2, 2, F): the weights as the matrix ((w, 1 - w), (1 - w, w)), which takes
        the two sides of a face to (p, q), and (X, Y) to (A_L, A_U)."""
        self._w = np.array(((w, 1.0 - w), (1.0 - w, w)))
        self._last: dict[str, Any] | None = None

    def _face_state(self, sides: NDArray) -> dict[str, Any]:
        """On the faces for concentrations ``sides`` = (lower, upper), (2, n, F): m =
        gammadot S_ij (n, n, F), (q, p) (2, n, F) and the coefficients (A_L, A_U) (2, n, F),
        in one compiled pass over the faces (:func:`_shared_state`; in numpy, its einsums,
        gathers and temporaries made a species heap 1.4x a size-class one)."""
        face = sides.shape[2:]
        if face != self.shear.shape:
            raise ValueError(f"concentrations on faces of shape {face} for a flux whose shear "
                             f"is on faces of shape {self.shear.shape} (give the shear on "
                             f"every face; take() cuts a flux to a subset of them)")
        n, flat = sides.shape[1], int(np.prod(face, dtype=int))
        m, qp, a = _shared_state(self._terms().reshape(4, n, n, flat),
                                 self.small, self._w.reshape(2, 2, flat),
                                 np.ascontiguousarray(sides).reshape(2, n, flat))
        return {"m": m, "qp": qp, "face": face, "coefficients": a.reshape((2, n) + face)}

    def _jacobian(self, state: dict[str, Any]) -> NDArray:
        """(dJ/d lower, dJ/d upper) (2, n, n, F): the pair products' derivatives, the
        coefficients on the diagonal and the slope terms in column small(ij), compiled
        (:func:`_shared_jacobian`)."""
        n = state["m"].shape[0]
        d = _shared_jacobian(self._terms().reshape(4, n, n, -1),
                             self.small, self._w.reshape(2, 2, -1), state["m"], state["qp"],
                             state["coefficients"].reshape(2, n, -1))
        return d.reshape((2, n, n) + state["face"])


class SharedWeightLogFlux:
    """The pair-split flux of the log-ratio law with one fitted weight per face, in O(n F).

    With a weight w_f shared by every pair of a face (from the largest pair Peclet number
    P_f = gammadot_f max|S_ij| h_f / D), and classes sorted by size, the flux is

        J_i = gammadot (p_i (S_< q)_i + q_i (S_> p)_i),
        p = w c_L + (1 - w) c_U  (a rising member's face value),  q = (1 - w) c_L + w c_U,

    where S_< and S_> are the strictly lower and upper triangles of S. For
    S_ij = B min(a_i, a_j) ln(a_i/a_j) both triangular products are prefix sums:
    (S_< x)_i = B (ln a_i sum_{j<i} a_j x_j - sum_{j<i} a_j ln a_j x_j) and
    (S_> x)_i = B a_i (ln a_i sum_{j>i} x_j - sum_{j>i} ln a_j x_j). The pair fluxes still
    cancel exactly, the scheme is still second order (w - 1/2 = O(h)), and a flux or a
    Jacobian-vector product costs O(n F) instead of O(n^2 F).

    Parameters
    ----------
    diameters : ndarray (n,)
        Class diameters, any order (sorted internally).
    B : float
        Prefactor of the law.
    shear, spacing, diffusivity
        As for :class:`PairFlux`.
    """

    def __init__(self, diameters: NDArray, B: float, shear: NDArray, spacing: NDArray,
                 diffusivity: float | NDArray, weight: NDArray | None = None) -> None:
        a = np.asarray(diameters, dtype=float)
        self.order = np.argsort(a)
        self.inverse = np.argsort(self.order)
        self.shear = np.asarray(shear, dtype=float)
        trailing = (1,) * self.shear.ndim
        self.a = a[self.order].reshape((-1,) + trailing)
        self.ell = np.log(self.a)
        self.B = float(B)
        s_max = self.B * float(np.max(np.minimum(a[:, None], a[None, :])
                                      * np.abs(np.log(a[:, None] / a[None, :]))))
        self.w = (shared_weight(s_max, self.shear, spacing, diffusivity) if weight is None
                  else np.asarray(weight, float))
        self.sorted = bool(np.all(self.order == np.arange(a.size)))
        self._flats: tuple | None = None

    def _faces(self, lower: NDArray, upper: NDArray) -> NDArray:
        """(gammadot p, gammadot q, gammadot S_< q, gammadot S_> p, A_L, A_U) over the sorted
        classes, one array (6, n, F) with the face axes flat (:func:`_log_flux_faces`)."""
        if not self.sorted:
            lower, upper = lower[self.order], upper[self.order]
        n, faces = lower.shape[0], lower[0].shape
        out = np.empty((6, n, lower[0].size))
        _log_flux_faces(self.a.reshape(-1), self.ell.reshape(-1), self.B, *self._flat(faces),
                        np.reshape(lower, (n, -1)), np.reshape(upper, (n, -1)), out)
        return out

    def _flat(self, faces: tuple[int, ...]) -> tuple[NDArray, NDArray]:
        """The weight and the shear on faces of shape ``faces``, each flat and contiguous
        (kept: a column's Newton solve asks for them at every residual and product)."""
        if self._flats is None or self._flats[0] != faces:
            self._flats = faces, tuple(np.ascontiguousarray(np.broadcast_to(x, faces)
                                                            ).reshape(-1)
                                       for x in (self.w, self.shear))
        return self._flats[1]

    def _unsorted(self, x: NDArray, faces: tuple[int, ...]) -> NDArray:
        x = x.reshape((x.shape[0],) + faces)
        return x if self.sorted else x[self.inverse]

    def coefficients(self, lower: NDArray, upper: NDArray) -> tuple[NDArray, NDArray]:
        """(A_L, A_U), shape (n, F), with J_i = lower_i A_L,i + upper_i A_U,i (input order)."""
        out, faces = self._faces(lower, upper), lower[0].shape
        return self._unsorted(out[4], faces), self._unsorted(out[5], faces)

    def flux(self, lower: NDArray, upper: NDArray) -> NDArray:
        a_lower, a_upper = self.coefficients(lower, upper)
        return lower * a_lower + upper * a_upper

    def jvp(self, lower: NDArray, upper: NDArray, d_lower: NDArray, d_upper: NDArray
            ) -> NDArray:
        """Directional derivative of the flux, (n, F), for changes d_lower, d_upper."""
        return self.linearize(lower, upper)[0](d_lower, d_upper)

    def linearize(self, lower: NDArray, upper: NDArray
                  ) -> tuple[Callable[[NDArray, NDArray], NDArray], NDArray, NDArray]:
        """The Jacobian-vector product at (lower, upper) as a function of (d_lower, d_upper)
        (the products that do not depend on the direction computed once), and the
        coefficients (A_L, A_U) of :meth:`coefficients`, which share those products."""
        o, sorted_ = self.order, self.sorted
        out, faces = self._faces(lower, upper), lower[0].shape
        n = out.shape[1]
        w = self._flat(faces)[0]
        a, ell = self.a.reshape(-1), self.ell.reshape(-1)

        def jvp(d_lower: NDArray, d_upper: NDArray) -> NDArray:
            if not sorted_:
                d_lower, d_upper = d_lower[o], d_upper[o]
            dj = np.empty((n, out.shape[2]))
            _log_flux_jvp(a, ell, self.B, w, np.reshape(d_lower, (n, -1)),
                          np.reshape(d_upper, (n, -1)), out, dj)
            return self._unsorted(dj, faces)
        return jvp, self._unsorted(out[4], faces), self._unsorted(out[5], faces)

    def take(self, index) -> "SharedWeightLogFlux":
        """The flux on a subset of the faces: ``index`` applies to the face axes."""
        out = object.__new__(SharedWeightLogFlux)
        out.__dict__.update(self.__dict__)
        out.shear, out.w, out._flats = self.shear[index], self.w[index], None
        trailing = (1,) * out.shear.ndim
        out.a = self.a.reshape((-1,) + trailing)
        out.ell = self.ell.reshape((-1,) + trailing)
        return out


@njit(cache=True)
def _shared_state(terms, small, w, sides):
    """:meth:`SharedWeightConcentrationFlux._face_state` on flat faces: terms (4, n, n, F)
    gammadot (s0, h, ...), small (n, n), w (2, 2, F) = ((w, 1 - w), (1 - w, w)), sides (2,
    n, F). Returns m_ij = gammadot (s0_ij + h_ij (c_L + c_U)_small(ij)) (n, n, F), (q, p)
    (2, n, F), q = (1 - w) c_L + w c_U, p = w c_L + (1 - w) c_U, and (A_L, A_U) = ((w,
    1 - w), (1 - w, w)) (X, Y) with X_i = sum_j m+_ij q_j, Y_i = sum_j m-_ij p_j."""
    n, faces = sides.shape[1], sides.shape[2]
    m = np.empty((n, n, faces))
    qp = np.empty((2, n, faces))
    a = np.empty((2, n, faces))
    for i in range(n):
        for f in range(faces):
            qp[0, i, f] = w[1, 0, f] * sides[0, i, f] + w[1, 1, f] * sides[1, i, f]
            qp[1, i, f] = w[0, 0, f] * sides[0, i, f] + w[0, 1, f] * sides[1, i, f]
    x = np.empty(faces)
    y = np.empty(faces)
    for i in range(n):
        x[:] = 0.0
        y[:] = 0.0
        for j in range(n):
            s = small[i, j]
            for f in range(faces):
                value = terms[0, i, j, f] + terms[1, i, j, f] * (sides[0, s, f] + sides[1, s, f])
                m[i, j, f] = value
                if value > 0.0:
                    x[f] += value * qp[0, j, f]
                else:
                    y[f] += value * qp[1, j, f]
        for f in range(faces):
            a[0, i, f] = w[0, 0, f] * x[f] + w[0, 1, f] * y[f]
            a[1, i, f] = w[1, 0, f] * x[f] + w[1, 1, f] * y[f]
    return m, qp, a


@njit(cache=True)
def _shared_jacobian(terms, small, w, m, qp, a):
    """:meth:`SharedWeightConcentrationFlux._jacobian` on flat faces (the arrays of
    :func:`_shared_state`): d[t, i, j] = w'_t0 p_i m+_ij + w'_t1 q_i m-_ij (w' the weights'
    rows swapped: (1 - w, w) below the face, (w, 1 - w) above) plus A_t,i on the diagonal,
    and the slope terms E_ij = gammadot h_ij P_ij, P_ij = p_i q_j where m_ij > 0 (i rises)
    else p_j q_i, in column small(ij): in place where that is j, summed onto the diagonal
    where it is i (terms[3] and terms[2]), on both sides of the face alike."""
    n, faces = m.shape[0], m.shape[2]
    d = np.empty((2, n, n, faces))
    diagonal = np.empty(faces)
    for i in range(n):
        diagonal[:] = 0.0
        for j in range(n):
            for f in range(faces):
                value = m[i, j, f]
                q, p = qp[0, i, f], qp[1, i, f]
                if value > 0.0:
                    below = w[1, 0, f] * p * value
                    above = w[0, 0, f] * p * value
                    product = p * qp[0, j, f]
                else:
                    below = w[1, 1, f] * q * value
                    above = w[0, 1, f] * q * value
                    product = qp[1, j, f] * q
                e = terms[3, i, j, f] * product
                d[0, i, j, f] = below + e
                d[1, i, j, f] = above + e
                diagonal[f] += terms[2, i, j, f] * product
        for f in range(faces):
            d[0, i, i, f] += diagonal[f] + a[0, i, f]
            d[1, i, i, f] += diagonal[f] + a[1, i, f]
    return d


@njit(cache=True)
def _blend(w, lower, upper):
    """The face weights' two blends of a face's lower and upper values, (p, q) =
    (w lower + (1 - w) upper, (1 - w) lower + w upper)."""
    return w * lower + (1.0 - w) * upper, (1.0 - w) * lower + w * upper


@njit(cache=True)
def _log_flux_faces(a, ell, B, w, shear, lower, upper, out):
    """:meth:`SharedWeightLogFlux._faces` over sorted classes, arrays (n, F): with
    p = w c_L + (1 - w) c_U and q = (1 - w) c_L + w c_U, into ``out`` (6, n, F)

        gammadot p, gammadot q, gammadot (S_< q), gammadot (S_> p),
        A_L = w gammadot (S_< q) + (1 - w) gammadot (S_> p),
        A_U = (1 - w) gammadot (S_< q) + w gammadot (S_> p),

    the triangles' prefix and suffix sums (class docstring) carried class by class: one
    pass up the classes, one down."""
    n, faces = lower.shape
    up, up_log = np.zeros(faces), np.zeros(faces)         # sum_{j<i} a_j q_j, and ln a_j
    for i in range(n):
        for f in range(faces):
            p, q = _blend(w[f], lower[i, f], upper[i, f])
            out[0, i, f] = shear[f] * p
            out[1, i, f] = shear[f] * q
            out[2, i, f] = shear[f] * B * (ell[i] * up[f] - up_log[f])
            up[f] += a[i] * q
            up_log[f] += ell[i] * a[i] * q
    down, down_log = np.zeros(faces), np.zeros(faces)     # sum_{j>i} p_j, and ln a_j p_j
    for i in range(n - 1, -1, -1):
        for f in range(faces):
            p = _blend(w[f], lower[i, f], upper[i, f])[0]
            sp = shear[f] * B * a[i] * (ell[i] * down[f] - down_log[f])
            out[3, i, f] = sp
            out[4, i, f] = w[f] * out[2, i, f] + (1.0 - w[f]) * sp
            out[5, i, f] = (1.0 - w[f]) * out[2, i, f] + w[f] * sp
            down[f] += p
            down_log[f] += ell[i] * p


@njit(cache=True)
def _log_flux_jvp(a, ell, B, w, d_lower, d_upper, faces, out):
    """:meth:`SharedWeightLogFlux.linearize`'s product over sorted classes, arrays (n, F),
    at the products ``faces`` of :func:`_log_flux_faces`: with dp = w dL + (1 - w) dU,
    dq = (1 - w) dL + w dU,

        dJ_i = dp_i gammadot (S_< q)_i + gammadot p_i (S_< dq)_i
               + dq_i gammadot (S_> p)_i + gammadot q_i (S_> dp)_i."""
    n, count = d_lower.shape
    up, up_log = np.zeros(count), np.zeros(count)         # sum_{j<i} a_j dq_j, and ln a_j
    for i in range(n):
        for f in range(count):
            dp, dq = _blend(w[f], d_lower[i, f], d_upper[i, f])
            low = B * (ell[i] * up[f] - up_log[f])
            out[i, f] = dp * faces[2, i, f] + faces[0, i, f] * low + dq * faces[3, i, f]
            up[f] += a[i] * dq
            up_log[f] += ell[i] * a[i] * dq
    down, down_log = np.zeros(count), np.zeros(count)     # sum_{j>i} dp_j, and ln a_j dp_j
    for i in range(n - 1, -1, -1):
        for f in range(count):
            dp = _blend(w[f], d_lower[i, f], d_upper[i, f])[0]
            out[i, f] += faces[1, i, f] * (B * a[i] * (ell[i] * down[f] - down_log[f]))
            down[f] += dp
            down_log[f] += ell[i] * dp
