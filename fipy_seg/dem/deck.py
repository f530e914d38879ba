"""LIGGGHTS input decks for a periodic inclined chute of a polydisperse mixture.

The chute is a box periodic in x (downslope), of size ``box`` = (Lx, Ly) [m], on a rough
base of frozen grains. Across (y) it is periodic too, or, with ``sidewall_friction`` set,
bounded by two flat frictional walls a gap Ly apart (the paper's chute: T = 1.76 cm, wall
friction 0.1). A run has two stages:

1. **Set-up** (:func:`setup_deck`): the base is made, either ``base="poured"``: grains of
   diameter ``base_diameter`` (default the largest class) poured onto a flat floor under
   vertical gravity and frozen where they come to rest (no longer integrated, zero
   velocity), or ``base="lattice"``: a stationary regular (hexagonal) monolayer on the floor
   whose diameters are uniform in ``base_size_range`` (the paper's "regular packing of
   1.0-1.5 mm spheres", a rough wall of glued spheres); then the grains of every class are
   placed at random, well mixed and at rest, in a region above the base (one insertion per
   class, exact counts, largest first), settled under vertical gravity, and a restart file
   is written.
2. **Flow chunks** (:func:`chunk_deck`): each reads the previous restart, tilts gravity to
   the chute angle, g = 9.81 (sin theta, 0, -cos theta) m/s^2, runs ``chunk_time`` seconds
   while dumping the flowing grains every ``dump_interval`` seconds, and writes the next
   restart.

Grain counts per class follow the volume fractions: N_i = round(f_i phi0 depth Lx Ly / v_i)
with v_i = pi a_i^3 / 6 and phi0 = 0.6, so ``depth`` is the settled bed depth above the base.

Contacts (atom type 1 for the base grains, the floor and the ceiling, type i + 2 for class i,
type n + 2 for the sidewalls when there are any):

* ``contact="hooke"`` (default; the model of the paper's DEM): linear spring-dashpot with
  k_n = m_eff (pi^2 + ln^2 e) / t_c^2, damping gamma_n = -2 ln(e) / t_c per unit effective
  mass, tangential spring k_t = 2 k_n / 7 with Coulomb friction, no tangential damping
  (LIGGGHTS ``hooke/stiffness``): the binary collision time t_c and restitution e of every
  pair of grains, m_eff = m_i m_j / (m_i + m_j), and of a grain against a sidewall (m_eff its
  own mass). Against type 1 (the frozen base, the floor) ``base_contact`` chooses:
  ``"reduced"`` (default, what LIGGGHTS's own hooke law does with frozen grains, and the
  recorded runs) takes the reduced mass with a base grain, so the contact lasts longer than
  t_c; ``"immovable"`` the grain's own mass for the spring and the damping (gamma_n raised
  by m_i / m_eff, LIGGGHTS damping with the reduced mass of the two atoms), so that a grain
  meets the base as a wall, with t_c and e (needed where heavy grains flow over small base
  grains: with the reduced mass they sink through it). Type 1 is also the floor and ceiling,
  which no flowing grain reaches through a base.
* ``contact="hertz"``: Hertz with history from Young's modulus and Poisson's ratio
  (LIGGGHTS ``hertz``).

The time step defaults to t_c / 20; for Hertz t_c is the collision time of the smallest pair
at an impact speed of 1 m/s.

Plain Python: writing a deck needs neither LIGGGHTS nor FiPy.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fipy_seg.base import checks as check
from fipy_seg.physics.sizes import SizeClasses

GRAVITY = 9.81
"""Magnitude of gravity [m/s^2]."""

PACKING = 0.6
"""Packing fraction assumed when converting the bed depth into grain counts."""

INSERT_PACKING = 0.2
"""Packing fraction of the loose, well-mixed state the grains are placed in."""

BASE_COVER = 1.4
"""Base grains poured, in random-monolayer equivalents (a monolayer of disks covers 0.82)."""

CONTACTS = ("hooke", "hertz")

BASES = ("poured", "lattice")
BASE_CONTACTS = ("reduced", "immovable")


def _flow_group(setup: "ChuteSetup") -> str:
    return "group flow type " + " ".join(str(t) for t in range(2, setup.n + 2))


def primes_above(start: int, count: int) -> list[int]:
    """The ``count`` smallest primes above ``start`` (LIGGGHTS wants seeds that are primes
    above 10000)."""
    out, k = [], max(int(start), 10000) + 1
    while len(out) < count:
        if k % 2 and all(k % p for p in range(3, int(k**0.5) + 1, 2)):
            out.append(k)
        k += 1
    return out


@dataclass(frozen=True)
class ChuteSetup:
    """Everything a periodic-chute DEM run needs; validated on construction.

    Attributes
    ----------
    classes : SizeClasses
        Diameters [m] and volume fractions of the mixture (a discrete mixture or binned
        distribution, any n >= 2).
    depth : float
        Settled bed depth above the base [m].
    box : (float, float)
        Lengths (Lx downslope, Ly across) [m]: a periodic side at least 5 largest diameters,
        a gap between sidewalls at least 4.
    angle : float
        Chute inclination [degrees].
    density : float
        Grain density [kg/m^3] of the base and, unless ``densities`` says otherwise, of
        every class.
    densities : tuple of float or None
        Grain density of each class [kg/m^3], in the order of ``classes`` (a mixture that
        differs in density as well as size); None: every class at ``density``.
    contact : {"hooke", "hertz"}
        Contact law (module docstring).
    contact_time : float
        Binary collision time t_c [s] (hooke).
    youngs_modulus, poisson : float
        Young's modulus [Pa] and Poisson's ratio (hertz).
    restitution, friction : float
        Normal restitution coefficient e (0 < e < 1) and Coulomb friction coefficient,
        for grain-grain and grain-base contacts.
    base : {"poured", "lattice"}
        How the frozen base is made (module docstring).
    base_contact : {"reduced", "immovable"}
        The effective mass of a grain's contact with type 1 (the base, the floor and the
        ceiling; module docstring, hooke only).
    base_diameter : float or None
        Diameter of the poured base grains [m]; None: the largest class.
    base_size_range : (float, float) or None
        Smallest and largest diameter of the lattice base's grains [m] (uniform between);
        required with ``base="lattice"``, refused otherwise.
    sidewall_friction : float or None
        Grain-sidewall Coulomb friction coefficient; None: periodic across (no sidewalls).
    timestep : float or None
        Integration step [s]; None: t_c / 20.
    settle_time, flow_time, chunk_time, dump_interval : float
        Settling under vertical gravity, flow on the incline, flow per restart chunk and the
        interval between dumped frames [s].
    seed : int
        Random seed (>= 0); the insertions use the primes above 10000 + 100 seed.
    """

    classes: SizeClasses
    depth: float = 0.02
    box: tuple[float, float] = (0.03, 0.03)
    angle: float = 27.0
    density: float = 2500.0
    densities: tuple[float, ...] | None = None
    contact: str = "hooke"
    contact_time: float = 1e-3
    youngs_modulus: float = 5e6
    poisson: float = 0.45
    restitution: float = 0.8
    friction: float = 0.4
    base: str = "poured"
    base_contact: str = "reduced"
    base_diameter: float | None = None
    base_size_range: tuple[float, float] | None = None
    sidewall_friction: float | None = None
    timestep: float | None = None
    settle_time: float = 0.5
    flow_time: float = 20.0
    chunk_time: float = 1.0
    dump_interval: float = 0.01
    seed: int = 1
    counts: tuple[int, ...] = field(init=False)

    def __post_init__(self) -> None:
        if not isinstance(self.classes, SizeClasses):
            raise TypeError(f"classes must be a SizeClasses, got {type(self.classes).__name__}")
        a = check.diameters("classes.diameters", self.classes.diameters)
        f = check.fractions("classes.fractions", self.classes.fractions, n=a.size)
        if a.max() > 0.1:
            raise ValueError(f"classes.diameters are in metres; got up to {a.max():g} m")
        for name in ("depth", "density", "contact_time", "youngs_modulus", "settle_time",
                     "flow_time", "chunk_time", "dump_interval"):
            check.positive(name, getattr(self, name))
        if self.densities is not None:
            rho = np.asarray(self.densities, dtype=float).ravel()
            if rho.size != a.size:
                raise ValueError(f"densities must give one density per class ({a.size}), "
                                 f"got {len(rho)}: {self.densities!r}")
            for k, v in enumerate(rho.tolist()):
                check.positive(f"densities[{k}] (class {a[k] * 1e3:.4g} mm)", v, "kg/m^3")
            object.__setattr__(self, "densities", tuple(float(v) for v in rho))
        if len(self.box) != 2:
            raise ValueError(f"box must be (Lx, Ly), got {self.box!r}")
        for k, v in enumerate(self.box):
            check.positive(f"box[{k}]", v)
        if self.box[0] < 5 * a.max() or (self.sidewall_friction is None
                                         and self.box[1] < 5 * a.max()):
            raise ValueError(f"box {self.box} m must be at least 5 largest diameters "
                             f"({5 * a.max():g} m) along each periodic side")
        if self.sidewall_friction is not None:
            check.nonnegative("sidewall_friction", self.sidewall_friction)
            if self.box[1] < 4 * a.max():
                raise ValueError(f"the sidewall gap box[1] = {self.box[1]:g} m must be at "
                                 f"least 4 largest diameters ({4 * a.max():g} m)")
        if not 0 < check.positive("angle", self.angle) < 60:
            raise ValueError(f"angle must lie in (0, 60) degrees, got {self.angle!r}")
        if not 0 < check.positive("restitution", self.restitution) < 1:
            raise ValueError(f"restitution must lie in (0, 1), got {self.restitution!r}")
        check.positive("friction", self.friction)
        if not 0 < check.positive("poisson", self.poisson) < 0.5:
            raise ValueError(f"poisson must lie in (0, 0.5), got {self.poisson!r}")
        if self.contact not in CONTACTS:
            raise ValueError(f"contact must be one of {CONTACTS}, got {self.contact!r}")
        if self.base not in BASES:
            raise ValueError(f"base must be one of {BASES}, got {self.base!r}")
        if self.base_contact not in BASE_CONTACTS:
            raise ValueError(f"base_contact must be one of {BASE_CONTACTS}, "
                             f"got {self.base_contact!r}")
        if self.base_contact != "reduced" and self.contact != "hooke":
            raise ValueError(f"base_contact={self.base_contact!r} applies to contact='hooke' "
                             f"only, got contact={self.contact!r}")
        if self.base_diameter is not None:
            check.positive("base_diameter", self.base_diameter)
        if self.base == "lattice":
            rng = self.base_size_range
            if rng is None or len(rng) != 2:
                raise ValueError("base='lattice' needs base_size_range = (smallest, largest) "
                                 f"diameter in m, got {rng!r}")
            lo, hi = (check.positive(f"base_size_range[{k}]", v, "m") for k, v in enumerate(rng))
            if lo > hi or hi > 0.1:
                raise ValueError(f"base_size_range must be (smallest, largest) in metres, "
                                 f"got {rng!r}")
            object.__setattr__(self, "base_size_range", (float(lo), float(hi)))
        elif self.base_size_range is not None:
            raise ValueError("base_size_range applies to base='lattice' only; "
                             f"base is {self.base!r}")
        if self.timestep is not None and check.positive("timestep", self.timestep) > 0.2 * self.t_c:
            raise ValueError(f"timestep {self.timestep:g} s is above t_c / 5 = "
                             f"{self.t_c / 5:g} s: contacts would not be resolved")
        if self.dump_interval < self.dt or self.chunk_time < self.dump_interval:
            raise ValueError(f"need timestep <= dump_interval <= chunk_time, got "
                             f"{self.dt:g}, {self.dump_interval:g}, {self.chunk_time:g} s")
        if abs(self.chunk_time / self.dump_interval
               - round(self.chunk_time / self.dump_interval)) > 1e-6 \
                or self.steps(self.chunk_time) % self.dump_every:
            raise ValueError(f"chunk_time ({self.chunk_time:g} s) must be a whole number of "
                             f"dump intervals ({self.dump_interval:g} s) and time steps")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) \
                or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        object.__setattr__(self, "classes", SizeClasses(a, f, self.classes.edges))
        counts = np.rint(f * PACKING * self.depth * self.box[0] * self.box[1]
                         / (np.pi / 6 * a**3)).astype(int)
        if np.any(counts < 1):
            empty = ", ".join(f"{d * 1e3:.4g} mm" for d in a[counts < 1])
            raise ValueError(f"classes {empty} get no grains in a {self.box} m box of depth "
                             f"{self.depth:g} m: enlarge the box or the depth, or use fewer bins")
        object.__setattr__(self, "counts", tuple(int(c) for c in counts))

    # -- derived quantities -------------------------------------------------------------
    @property
    def n(self) -> int:
        return self.classes.n

    @property
    def d_base(self) -> float:
        """Diameter of the base grains [m] (the lattice's: their mean)."""
        if self.base == "lattice":
            return float(np.mean(self.base_size_range))
        return float(self.classes.diameters.max() if self.base_diameter is None
                     else self.base_diameter)

    @property
    def types(self) -> int:
        """Atom types: the base, the n classes and, with sidewalls, the walls' material."""
        return self.n + 1 + (self.sidewall_friction is not None)

    @property
    def diameters(self) -> NDArray:
        """Diameters of the atom types 1..n+1 (type 1 is the base) [m]."""
        return np.append(self.d_base, self.classes.diameters)

    @property
    def class_densities(self) -> NDArray:
        """Grain density of each class [kg/m^3] (``densities``, or ``density`` for all)."""
        if self.densities is None:
            return np.full(self.n, float(self.density))
        return np.asarray(self.densities, dtype=float)

    @property
    def type_densities(self) -> NDArray:
        """Densities of the atom types 1..n+1 (type 1 is the base) [kg/m^3]."""
        return np.append(self.density, self.class_densities)

    @property
    def bulk_density(self) -> float:
        """Volume-weighted mean grain density of the mixture [kg/m^3] (the lithostatic
        pressure's rho_s)."""
        return float(self.class_densities @ self.classes.fractions)

    @property
    def masses(self) -> NDArray:
        """Masses of every atom type [kg]; the sidewalls' is infinite."""
        m = self.type_densities * np.pi / 6 * self.diameters**3
        return np.append(m, np.inf) if self.sidewall_friction is not None else m

    def lattice_base(self) -> tuple[NDArray, NDArray]:
        """(centres (k, 3), diameters (k,)) of the lattice base [m]: a hexagonal monolayer
        at the spacing of the largest base grain (stretched so that Lx holds a whole number
        of spacings, the base being periodic), rows inside the sidewall gap, each grain
        resting on the floor; diameters uniform in ``base_size_range`` from ``seed``."""
        lo, hi = self.base_size_range
        lx, ly = self.box
        cols = max(1, int(lx // hi))
        sx = lx / cols
        sy = sx * math.sqrt(3) / 2
        rows = int((ly - hi) // sy) + 1 if self.sidewall_friction is not None \
            else max(1, int(ly // sy))
        y0 = hi / 2 if self.sidewall_friction is not None else sy / 2
        jj, ii = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
        x = (ii + 0.5 * (jj % 2) + 0.25) * sx
        y = y0 + jj * sy
        d = np.random.default_rng(self.seed).uniform(lo, hi, x.size)
        return np.column_stack([x.ravel(), y.ravel(), d / 2]), d

    @property
    def t_c(self) -> float:
        """Binary collision time [s] (Hertz: smallest pair at 1 m/s)."""
        if self.contact == "hooke":
            return float(self.contact_time)
        m, r = self.masses.min(), self.diameters.min() / 2
        e_star = self.youngs_modulus / (2 * (1 - self.poisson**2))
        m_eff, r_eff = m / 2, r / 2
        return float(2.87 * (m_eff**2 / (r_eff * e_star**2 * 1.0)) ** 0.2)

    @property
    def dt(self) -> float:
        return float(self.timestep if self.timestep is not None else self.t_c / 20)

    @property
    def particles(self) -> int:
        return int(sum(self.counts))

    @property
    def base_count(self) -> int:
        if self.base == "lattice":
            return int(self.lattice_base()[1].size)
        return int(math.ceil(BASE_COVER * 0.82 * self.box[0] * self.box[1]
                             / (np.pi * self.d_base**2 / 4)))

    @property
    def base_top(self) -> float:
        """Top of the base region (the poured grains fall into it) [m]."""
        if self.base == "lattice":
            return float(self.base_size_range[1])
        return 4.0 * self.d_base

    @property
    def insert_top(self) -> float:
        return self.base_top + self.depth * PACKING / INSERT_PACKING

    @property
    def box_top(self) -> float:
        return self.insert_top + 2 * float(self.classes.diameters.max())

    def steps(self, seconds: float) -> int:
        return max(1, int(round(seconds / self.dt)))

    @property
    def dump_every(self) -> int:
        return self.steps(self.dump_interval)

    @property
    def chunks(self) -> int:
        return int(math.ceil(self.flow_time / self.chunk_time - 1e-9))

    def with_(self, **changes: Any) -> "ChuteSetup":
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The inputs as plain JSON-ready values (diameters in metres)."""
        out = {k: v for k, v in asdict(self).items() if k not in ("classes", "counts")}
        out["box"] = list(self.box)
        if self.densities is not None:
            out["densities"] = list(self.densities)
        if self.base_size_range is not None:
            out["base_size_range"] = list(self.base_size_range)
        out.update(diameters=self.classes.diameters.tolist(),
                   fractions=self.classes.fractions.tolist(),
                   edges=None if self.classes.edges is None else self.classes.edges.tolist(),
                   counts=list(self.counts), base_count=self.base_count, dt=self.dt,
                   t_c=self.t_c)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "ChuteSetup":
        """Inverse of :meth:`to_dict`."""
        data = dict(data)
        edges = data.pop("edges", None)
        classes = SizeClasses(np.asarray(data.pop("diameters"), float),
                              np.asarray(data.pop("fractions"), float),
                              None if edges is None else np.asarray(edges, float))
        for key in ("counts", "base_count", "dt", "t_c"):
            data.pop(key, None)
        data["box"] = tuple(data["box"])
        if data.get("densities") is not None:
            data["densities"] = tuple(data["densities"])
        if data.get("base_size_range") is not None:
            data["base_size_range"] = tuple(data["base_size_range"])
        return cls(classes=classes, **data)


# -- contact tables ----------------------------------------------------------------------

def _pair_table(values: NDArray) -> str:
    n = values.shape[0]
    return f"{n} " + " ".join(f"{v:.10g}" for v in values.ravel())


def contact_tables(setup: ChuteSetup) -> dict[str, NDArray]:
    """Per type-pair contact constants of the hooke law: k_n, k_t [N/m], gamma_n, gamma_t
    [1/s] (per unit effective mass)."""
    m = setup.masses
    a, b = np.meshgrid(m, m, indexing="ij")
    # a wall (infinite mass) against a grain: the grain's own mass
    with np.errstate(invalid="ignore"):
        m_eff = np.where(np.isinf(a), b, np.where(np.isinf(b), a, a * b / (a + b)))
    m_eff[~np.isfinite(m_eff)] = m[np.isfinite(m)].max()
    ln_e = math.log(setup.restitution)
    gamma = np.full_like(m_eff, -2 * ln_e / setup.t_c)
    if setup.base_contact == "immovable":
        # type 1 (the frozen base) does not move when a grain hits it: the spring and the
        # damping of the grain's own mass (with the reduced mass a heavy grain on small base
        # grains meets a spring softer by their mass ratio and sinks through the base).
        # LIGGGHTS still damps with gamma_n times the reduced mass of the two atoms, so
        # gamma_n is raised by m / m_eff to damp with the grain's mass
        classes = slice(1, setup.n + 1)             # not the sidewalls' type, if any
        gamma[0, classes] *= m[classes] / m_eff[0, classes]
        gamma[classes, 0] = gamma[0, classes]
        m_eff[0, classes] = m[classes]
        m_eff[classes, 0] = m[classes]
    kn = m_eff * (math.pi**2 + ln_e**2) / setup.t_c**2
    return {"kn": kn, "kt": 2.0 / 7.0 * kn, "gamman": gamma, "gammat": np.zeros_like(kn)}


def _material(setup: ChuteSetup) -> list[str]:
    types = setup.types
    friction = np.full((types, types), setup.friction)
    if setup.sidewall_friction is not None:
        friction[-1, :] = friction[:, -1] = setup.sidewall_friction
    lines = [f"fix m_fric all property/global coefficientFriction peratomtypepair "
             f"{_pair_table(friction)}"]
    if setup.contact == "hooke":
        for name, table in contact_tables(setup).items():
            lines.append(f"fix m_{name} all property/global {name} peratomtypepair "
                         f"{_pair_table(table)}")
    else:
        lines += ["fix m_E all property/global youngsModulus peratomtype "
                  + " ".join([f"{setup.youngs_modulus:.10g}"] * types),
                  "fix m_nu all property/global poissonsRatio peratomtype "
                  + " ".join([f"{setup.poisson:.10g}"] * types),
                  f"fix m_e all property/global coefficientRestitution peratomtypepair "
                  f"{_pair_table(np.full((types, types), setup.restitution))}"]
    return lines


def _model(setup: ChuteSetup) -> tuple[str, str]:
    """(model and tangential model, their keywords): walls take the keywords last."""
    if setup.contact == "hooke":
        return ("model hooke/stiffness tangential history",
                "tangential_damping off limitForce on")
    return "model hertz tangential history", ""


def _header(setup: ChuteSetup) -> list[str]:
    across = "p" if setup.sidewall_friction is None else "f"
    return ["atom_style granular", "atom_modify map array", f"boundary p {across} f", "newton off",
            "communicate single vel yes", "units si", "processors 1 1 1"]


def _physics(setup: ChuteSetup) -> list[str]:
    d_min = float(setup.classes.diameters.min())
    model, keywords = _model(setup)
    return ([f"neighbor {0.5 * d_min:.6g} bin", "neigh_modify delay 0"] + _material(setup)
            + [f"pair_style gran {model} {keywords}", "pair_coeff * *",
               f"timestep {setup.dt:.10g}",
               f"fix floor all wall/gran {model} primitive type 1 zplane 0.0 {keywords}",
               f"fix ceiling all wall/gran {model} primitive type 1 "
               f"zplane {setup.box_top:.10g} {keywords}"]
            + ([] if setup.sidewall_friction is None else
               [f"fix sidewall_{k} all wall/gran {model} primitive type {setup.types} "
                f"yplane {y:.10g} {keywords}" for k, y in (("lo", 0.0), ("hi", setup.box[1]))])
            + [
               _flow_group(setup),
               "group base type 1"])


def _thermo(every: int) -> list[str]:
    return ["variable ux equal vcm(flow,x)", "variable uz equal vcm(flow,z)",
            "thermo_style custom step atoms ke v_ux v_uz", f"thermo {every}",
            "thermo_modify lost error norm no"]



def _poured_base(setup: ChuteSetup, seeds) -> list[str]:
    """Base grains poured into the base region, settled and frozen."""
    lx, ly = setup.box
    lines: list[str] = []
    rb = setup.d_base / 2
    lines += [f"region base_region block 0 {lx:.10g} 0 {ly:.10g} 0 {setup.base_top:.10g} "
              "units box",
              f"fix pts_base all particletemplate/sphere {next(seeds)} atom_type 1 "
              f"density constant {setup.density:.10g} radius constant {rb:.10g}",
              f"fix pdd_base all particledistribution/discrete {next(seeds)} 1 pts_base 1.0",
              f"fix ins_base all insert/pack seed {next(seeds)} distributiontemplate pdd_base "
              f"insert_every once overlapcheck yes all_in yes maxattempt 2000 "
              f"particles_in_region {setup.base_count} region base_region",
              "run 1", "unfix ins_base", "group base type 1",
              "fix integrate_base base nve/sphere",
              f"run {setup.steps(0.15)}", "unfix integrate_base",
              "velocity base set 0.0 0.0 0.0",
              "set group base omegax 0.0 omegay 0.0 omegaz 0.0"]
    return lines


def setup_deck(setup: ChuteSetup, restart: str) -> str:
    """The set-up stage: base, well-mixed grains, settling; writes ``restart``."""
    lx, ly = setup.box
    types = setup.types
    seeds = iter(primes_above(10000 + 100 * setup.seed, 4 * types + 4))
    lines = [f"# fipy_seg periodic chute, set-up stage: {setup.particles} grains of "
             f"{setup.n} classes on {setup.base_count} base grains"] + _header(setup)
    lines += [f"region domain block 0 {lx:.10g} 0 {ly:.10g} 0 {setup.box_top:.10g} units box",
              f"create_box {types} domain"] + _physics(setup)
    lines += [f"fix gravity all gravity {GRAVITY} vector 0.0 0.0 -1.0"]
    lines += _thermo(setup.steps(0.05))
    if setup.base == "lattice":
        centres, diam = setup.lattice_base()
        lines += [f"create_atoms 1 single {x:.10g} {y:.10g} {z:.10g} units box"
                  for x, y, z in centres]
        lines += [f"set atom {k + 1} diameter {d:.10g} density {setup.density:.10g}"
                  for k, d in enumerate(diam)]
        lines += ["group base type 1", "velocity base set 0.0 0.0 0.0"]
    else:
        lines += _poured_base(setup, seeds)
    # the mixture: one insertion per class, largest first, exact cumulative counts
    lines += [f"region mix_region block 0 {lx:.10g} 0 {ly:.10g} {setup.base_top:.10g} "
              f"{setup.insert_top:.10g} units box"]
    order = np.argsort(setup.classes.diameters)[::-1]
    total = 0
    for i in order:
        t = i + 2
        total += setup.counts[i]
        lines += [f"fix pts{t} all particletemplate/sphere {next(seeds)} atom_type {t} "
                  f"density constant {setup.class_densities[i]:.10g} "
                  f"radius constant {setup.classes.diameters[i] / 2:.10g}",
                  f"fix pdd{t} all particledistribution/discrete {next(seeds)} 1 pts{t} 1.0",
                  f"fix ins{t} all insert/pack seed {next(seeds)} distributiontemplate pdd{t} "
                  f"insert_every once overlapcheck yes all_in yes maxattempt 5000 "
                  f"particles_in_region {total} region mix_region",
                  "run 1", f"unfix ins{t}"]
    lines += [_flow_group(setup),
              "fix integrate flow nve/sphere", f"run {setup.steps(setup.settle_time)}",
              # flow time is step * dt from here
              "reset_timestep 0", f"write_restart {restart}"]
    return "\n".join(lines) + "\n"


def chunk_deck(setup: ChuteSetup, previous: str, restart: str, dump_pattern: str,
               seconds: float) -> str:
    """One flow chunk: read ``previous``, tilt gravity, run ``seconds`` with dumps of the
    flowing grains (``dump_pattern`` with a ``*`` for the step), write ``restart``."""
    theta = math.radians(setup.angle)
    lines = [f"# fipy_seg periodic chute, flow chunk of {seconds:g} s at {setup.angle:g} deg"]
    lines += _header(setup) + [f"read_restart {previous}"] + _physics(setup)
    lines += [f"fix gravity all gravity {GRAVITY} vector {math.sin(theta):.12g} 0.0 "
              f"{-math.cos(theta):.12g}",
              "fix integrate flow nve/sphere"] + _thermo(setup.steps(0.05))
    lines += [f"dump frames flow custom {setup.dump_every} {dump_pattern} "
              "id type x y z vx vy vz",
              "dump_modify frames sort id", f"run {setup.steps(seconds)}",
              f"write_restart {restart}"]
    return "\n".join(lines) + "\n"
