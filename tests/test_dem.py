"""DEM validation: decks, frames, exact slab volumes, the profile measurements on synthetic
grains with known answers, the calibration on a model profile, and the tiny preset run end
to end through LIGGGHTS (skipped with a message where LIGGGHTS is not installed, unless
FIPY_SEG_REQUIRE_LIGGGHTS is set, as in CI)."""

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fipy_seg import discrete
from fipy_seg.dem import compare
from fipy_seg.dem.deck import ChuteSetup, chunk_deck, contact_tables, primes_above, setup_deck
from fipy_seg.dem.engine import EngineNotFound, find_liggghts, same_inputs
from fipy_seg.dem.frames import Frames, read_dump
from fipy_seg.dem.presets import preset
from fipy_seg.dem.profiles import Profiles, measure, sphere_volume_below

TRI = discrete([1e-3, 2e-3, 3e-3], [1 / 3] * 3)


def test_grain_counts_follow_the_volume_fractions():
    s = ChuteSetup(TRI, depth=0.025, box=(0.03, 0.03))
    v = np.pi / 6 * TRI.diameters**3 * np.array(s.counts)
    np.testing.assert_allclose(v / v.sum(), 1 / 3, rtol=2e-3)
    assert v.sum() == pytest.approx(0.6 * 0.025 * 0.03**2, rel=1e-3)


def test_contact_constants_give_the_collision_time_and_restitution():
    """Linear spring-dashpot m x'' + m g x' + k x = 0: t_c = pi / sqrt(k/m - g^2/4) and
    e = exp(-g t_c / 2) for every pair (closed form)."""
    s = ChuteSetup(TRI, contact_time=1e-3, restitution=0.8)
    t = contact_tables(s)
    m = s.masses
    m_eff = m[:, None] * m[None, :] / (m[:, None] + m[None, :])
    omega = np.sqrt(t["kn"] / m_eff - t["gamman"] ** 2 / 4)
    np.testing.assert_allclose(np.pi / omega, 1e-3, rtol=1e-12)
    np.testing.assert_allclose(np.exp(-t["gamman"] * np.pi / omega / 2), 0.8, rtol=1e-12)
    np.testing.assert_allclose(t["kt"], 2 / 7 * t["kn"])
    assert s.dt == pytest.approx(5e-5)


def test_decks_carry_the_set_up():
    s = ChuteSetup(TRI, depth=0.025, box=(0.03, 0.03), angle=24.0)
    deck = setup_deck(s, "restart/stage0.restart")
    assert "pair_style gran model hooke/stiffness tangential history" in deck
    totals = [int(line.split("particles_in_region")[1].split()[0])
              for line in deck.splitlines() if "particles_in_region" in line]
    assert totals == [s.base_count, s.counts[2], s.counts[2] + s.counts[1], s.particles]
    chunk = chunk_deck(s, "a.restart", "b.restart", "frames/f_*.dump", 1.0)
    g = f"{math.sin(math.radians(24)):.12g} 0.0 {-math.cos(math.radians(24)):.12g}"
    assert f"vector {g}" in chunk and "run 20000" in chunk and "write_restart b.restart" in chunk
    assert primes_above(10000, 3) == [10007, 10009, 10037]


@pytest.mark.parametrize("changes, error, match", [
    (dict(box=(0.01, 0.03)), ValueError, "at least 5 largest diameters"),
    (dict(depth=-1.0), ValueError, "depth must be a finite number > 0"),
    (dict(angle=75.0), ValueError, "angle must lie in"),
    (dict(restitution=1.2), ValueError, "restitution must lie in"),
    (dict(contact="spring"), ValueError, "contact must be one of"),
    (dict(timestep=1e-3), ValueError, "timestep .* is above t_c / 5"),
    (dict(seed=-3), ValueError, "seed must be an integer"),
    (dict(chunk_time=0.015), ValueError, "whole number of dump intervals"),
    (dict(depth="deep"), TypeError, "depth must be a number"),
    (dict(box=(0.03, 0.01), sidewall_friction=0.1), ValueError, "at least 4 largest"),
    (dict(base="lattice"), ValueError, "needs base_size_range"),
    (dict(base_size_range=(1e-3, 2e-3)), ValueError, "applies to base='lattice' only"),
    (dict(base="lattice", base_size_range=(2e-3, 1e-3)), ValueError, "smallest, largest"),
    (dict(base="glued"), ValueError, "base must be one of"),
    (dict(sidewall_friction=-0.1), ValueError, "sidewall_friction"),
])
def test_bad_set_ups_are_refused(changes, error, match):
    with pytest.raises(error, match=match):
        ChuteSetup(TRI, **changes)


def test_the_paper_preset_is_the_chute_of_its_section_3_2():
    """Seed section 3.2 and figure 2: 28 deg, 6.2 cm deep, sidewalls 1.76 cm apart with
    grain-wall friction 0.1, a lattice base of 1.0-1.5 mm spheres, the log-normal by volume
    (sigma 0.3, median 2 mm) truncated to 1-4 mm. The bin fractions are checked against
    the log-normal's own CDF (scipy, independent of the binning code) to 1e-12."""
    from scipy.stats import lognorm

    s, window = preset("paper")
    assert (s.angle, s.depth, s.box, s.sidewall_friction, s.friction) == \
        (28.0, 0.062, (0.04, 0.0176), 0.1, 0.4)
    assert s.base == "lattice" and s.base_size_range == (1.0e-3, 1.5e-3)
    assert window == (30.0, 60.0) and s.flow_time >= 60.0
    edges = np.linspace(1e-3, 4e-3, 11)
    cdf = lognorm(0.3, scale=2e-3).cdf(edges)
    np.testing.assert_allclose(s.classes.fractions, np.diff(cdf) / (cdf[-1] - cdf[0]),
                               rtol=1e-12)
    np.testing.assert_allclose(s.classes.diameters, 0.5 * (edges[1:] + edges[:-1]))
    # the estimate of the DEM notes for a 4 cm periodic length: 9,000-12,000 grains with
    # the base (8,875 + 338 counted)
    assert 8_500 < s.particles + s.base_count < 12_000


def test_the_lattice_base_is_a_regular_monolayer_inside_the_gap():
    """Hexagonal lattice at the largest base diameter: no two base grains overlap (across
    the periodic x boundary too), each rests on the floor inside the sidewall gap, the
    diameters are uniform in the range (mean within 3 standard errors), and the count is
    the hexagonal cell's (Lx / s columns, rows of s sqrt(3)/2 inside the gap)."""
    s, _ = preset("paper")
    centres, d = s.lattice_base()
    lx, ly = s.box
    assert d.min() >= 1.0e-3 and d.max() <= 1.5e-3 and d.size == s.base_count
    se = 0.5e-3 / math.sqrt(12 * d.size)
    assert abs(d.mean() - 1.25e-3) < 3 * se
    np.testing.assert_allclose(centres[:, 2], d / 2)
    assert np.all(centres[:, 1] - d / 2 >= 0) and np.all(centres[:, 1] + d / 2 <= ly)
    dx = centres[:, None, 0] - centres[None, :, 0]
    dx -= lx * np.round(dx / lx)
    gap = np.hypot(dx, centres[:, None, 1] - centres[None, :, 1]) - (d[:, None] + d[None, :]) / 2
    np.fill_diagonal(gap, np.inf)
    assert gap.min() >= -1e-12
    cols = int(lx // 1.5e-3)
    rows = int((ly - 1.5e-3) // (lx / cols * math.sqrt(3) / 2)) + 1
    assert d.size == cols * rows == 26 * 13


def test_sidewalls_and_the_lattice_base_reach_the_decks():
    s, _ = preset("paper")
    deck = setup_deck(s, "restart/stage0.restart")
    assert "boundary p f f" in deck and f"create_box {s.n + 2} domain" in deck
    walls = [line for line in deck.splitlines() if "yplane" in line]
    assert len(walls) == 2 and all(f"primitive type {s.n + 2}" in w for w in walls)
    assert deck.count("create_atoms 1 single") == s.base_count
    fric = next(line for line in deck.splitlines() if "coefficientFriction" in line)
    table = np.array(fric.split("peratomtypepair")[1].split()[1:], float).reshape(12, 12)
    assert np.all(table[-1, :] == 0.1) and np.all(table[:-1, :-1] == 0.4)
    # a grain against a wall (infinite mass) keeps t_c: k_n = m (pi^2 + ln^2 e) / t_c^2
    kn = contact_tables(s)["kn"]
    m = s.masses[1:-1]
    np.testing.assert_allclose(kn[-1, 1:-1], m * (math.pi**2 + math.log(0.8) ** 2) / 1e-6,
                               rtol=1e-12)
    chunk = chunk_deck(s, "a.restart", "b.restart", "frames/f_*.dump", 1.0)
    assert "boundary p f f" in chunk and chunk.count("yplane") == 2


def test_a_class_with_no_grain_is_refused():
    with pytest.raises(ValueError, match="get no grains"):
        ChuteSetup(discrete([1e-3, 3e-3], [0.9999, 0.0001]), depth=0.005, box=(0.015, 0.015))


@pytest.mark.parametrize("name", ["validation", "paper"])
def test_set_up_round_trips_through_json(name):
    s = preset(name, seed=7)[0]
    assert ChuteSetup.from_dict(json.loads(json.dumps(s.to_dict()))).to_dict() == s.to_dict()


def test_missing_engine_says_how_to_install_it():
    with pytest.raises(EngineNotFound, match="apt-get install -y --no-install-recommends liggghts"):
        find_liggghts("no-such-liggghts-binary")


def test_dump_files_are_read_and_chunks_joined(tmp_path):
    rows = "\n".join(f"{i + 10} {2 + i % 2} {0.001 * i} 0.002 {0.003 * i} 0.1 0 {0.01 * i}"
                     for i in range(4))
    for step, name in ((0, "a"), (400, "b")):
        (tmp_path / f"{name}.dump").write_text(
            f"ITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ATOMS\n4\nITEM: BOX BOUNDS pp pp ff\n"
            f"0 1\n0 1\n0 1\nITEM: ATOMS id type x y z vx vy vz\n{rows}\n")
    step, table = read_dump(tmp_path / "a.dump")
    assert step == 0 and table.shape == (4, 8)
    f = Frames.from_dumps([tmp_path / "b.dump", tmp_path / "a.dump"], dt=5e-5)
    np.testing.assert_allclose(f.time, [0.0, 0.02])
    np.testing.assert_array_equal(f.types, [0, 1, 0, 1])
    joined = Frames.concatenate([f, f.select(np.array([False, True]))])
    assert joined.count == 2
    (tmp_path / "cut.dump").write_text("ITEM: TIMESTEP\n1\n")
    with pytest.raises(ValueError, match="not a LIGGGHTS custom dump"):
        read_dump(tmp_path / "cut.dump")


def test_slab_volumes_of_spheres_are_exact():
    centres = np.array([0.5, 1.0, 2.3])
    radii = np.array([0.5, 0.25, 0.7])
    edges = np.linspace(-1.0, 4.0, 51)
    slabs = np.diff(sphere_volume_below(edges, centres, radii), axis=1)
    np.testing.assert_allclose(slabs.sum(axis=1), 4 / 3 * np.pi * radii**3, rtol=1e-13)
    half = sphere_volume_below(np.array([1.0]), np.array([1.0]), np.array([0.3]))[0, 0]
    assert half == pytest.approx(2 / 3 * np.pi * 0.3**3, rel=1e-13)


def _synthetic_frames(rng, frames=60, grains=3000, depth=0.012, shear=40.0, D=2e-6,
                      dt=0.01):
    """Grains of two sizes uniform in a 2 cm box, streaming at u = shear z, random-walking
    in z with diffusivity D (reflected at the walls): profiles with known answers."""
    types = rng.integers(0, 2, grains)
    z = rng.uniform(0.002, depth, grains)
    zs, vxs, vzs = [], [], []
    for _ in range(frames):
        zs.append(z.copy())
        vxs.append(shear * z)
        vzs.append(np.zeros(grains))
        z = z + rng.normal(0, np.sqrt(2 * D * dt), grains)
        z = np.where(z < 0.002, 0.004 - z, np.where(z > depth, 2 * depth - z, z))
    arr = lambda v: np.array(v, dtype=np.float32)                       # noqa: E731
    return Frames(time=np.arange(frames) * dt, ids=np.arange(grains), types=types,
                  x=arr(zs), z=arr(zs), vx=arr(vxs), vz=arr(vzs))


def test_profiles_recover_a_known_flow():
    rng = np.random.default_rng(4)
    setup = ChuteSetup(discrete([1e-3, 1.5e-3], [0.5, 0.5]), depth=0.01, box=(0.02, 0.02))
    frames = _synthetic_frames(rng)
    p = measure(frames, setup, (0.0, 0.59), dz=5e-4, blocks=2)
    core = (p.z > 0.004) & (p.z < 0.010)
    np.testing.assert_allclose(p.gammadot[core], 40.0, rtol=0.05)      # sampling noise 3 %
    np.testing.assert_allclose(p.D[core], 2e-6, rtol=0.1)
    # the volume held by the slabs is the grains' volume, every frame
    volume = (np.pi / 6 * setup.classes.diameters[frames.types] ** 3).sum()
    assert p.phi.sum() * p.dz * 0.02**2 == pytest.approx(volume, rel=1e-6)


def _model_profiles(B=0.26, gamma_dot=40.0, D=3e-6, delta=0.012, cells=240):
    """The model's own steady profile as if measured: zero drift, constant shear and D."""
    from fipy_seg.geometries.chute import solve_steady

    a = np.array([1e-3, 2e-3, 3e-3])
    d0 = 2e-3
    gamma = d0 * gamma_dot * delta / D
    r = solve_steady(a / d0, [1 / 3] * 3, Gamma=gamma, constraint="mass", cells=cells, B=B)
    z = (r.z + 1) * delta
    nz = z.size
    p = Profiles(z=z, dz=delta / cells, c=r.phi, phi=np.full(nz, 0.6), u=gamma_dot * z,
                 gammadot=np.full(nz, gamma_dot), D=np.full(nz, D), drift=np.zeros((3, nz)),
                 w=np.zeros(nz), bottom=0.0, top=delta, window=(0.0, 1.0), frames=1)
    p.blocks = [p, p]
    return p, a


@pytest.mark.parametrize("B", [0.26, 0.05])
def test_calibration_recovers_B_from_a_model_steady_state(B):
    """At a steady state the drift vanishes and D dc/dz / c is the percolation velocity: the
    fit returns the model's B (to its discretisation, 1e-3 measured), and the model rerun
    with it lands on the profile."""
    p, a = _model_profiles(B=B)
    cal = compare.calibrate(p, a)
    assert cal.B == pytest.approx(B, rel=5e-3)
    if B < 0.1:
        # the whole table is identifiable only where the classes still overlap: at B = 0.26
        # the 1 mm and 3 mm grains barely meet, and S_13 is not determined
        pair = np.minimum(a[:, None], a[None, :]) * np.log(a[:, None] / a[None, :])
        np.testing.assert_allclose(cal.table, B * pair, rtol=0.02, atol=2e-6)
    assert cal.D_coefficient > 0
    model, info = compare.model_profile(p, a, law=cal.law())
    assert compare.distances(compare.on_dem_slabs(model, p), p, a)["L1_max"] < 0.02


# -- closures that follow the local state in the model chute --------------------------------


def _layer(D=3e-6, gamma_dot=40.0, delta=0.012, slabs=120, a=(1e-3, 2e-3), window=(0.0, 1.0)):
    """Profiles of a well-mixed layer with prescribed kinematics: slabs tiling [0, delta],
    uniform shear, packing 0.6, diffusivity ``D`` (a number or one per slab)."""
    z = (np.arange(slabs) + 0.5) * delta / slabs
    n = len(a)
    p = Profiles(z=z, dz=delta / slabs, c=np.full((n, slabs), 1 / n), phi=np.full(slabs, 0.6),
                 u=gamma_dot * z, gammadot=np.full(slabs, gamma_dot),
                 D=np.broadcast_to(np.asarray(D, float), (slabs,)).copy(),
                 drift=np.zeros((n, slabs)), w=np.zeros(slabs), bottom=0.0, top=delta,
                 window=window, frames=1)
    return p, np.array(a)


def _run(p, a, name="synthetic"):
    from fipy_seg.dem.crossfit import Run

    return Run(name, p, a, 2500.0, 24.0, "synthetic layer")


def _measured(p, a, law, segregation, diffusion=None):
    """The layer as a DEM would measure the model's steady state: zero drift, the model's
    concentrations at the slab centres."""
    result, _ = compare.model_profile(p, a, law, diffusion, segregation, cells=800)
    p.c = compare.on_dem_slabs(result, p)
    return p


def test_a_constant_segregation_factor_is_the_constant_B_path():
    """b(z) = 0.37 at every slab with B / 0.37 is the constant-B model, steady and from well
    mixed, on the validation record's kinematics (shear from 6 to 190 1/s): equal to 1e-12
    (measured 2e-16 and 3e-16). ConstantB through position_factor gives eq. 2.3 with the
    same B and b = 1 exactly (measured), so the same numbers."""
    from fipy_seg.dem.crossfit import Run
    from fipy_seg.physics.closures import ConstantB
    from fipy_seg.physics.percolation import LogRatioLaw

    with np.load(RECORD / "profiles.npz") as data:
        p = Profiles.from_arrays(data)
    run = Run.from_setup("validation/dem", preset("validation")[0], p)
    a = run.diameters
    plain, _ = compare.model_profile(p, a, LogRatioLaw(0.05))
    factor = np.full(p.z.size, 0.37)
    scaled, info = compare.model_profile(p, a, LogRatioLaw(0.05 / 0.37), segregation=factor)
    assert np.abs(scaled.phi - plain.phi).max() < 1e-12
    assert info["segregation_factor"] == pytest.approx(0.37, rel=1e-15)
    developing = compare.model_transient(p, a, LogRatioLaw(0.05))
    assert np.abs(compare.model_transient(p, a, LogRatioLaw(0.05 / 0.37), segregation=factor)
                  - developing).max() < 1e-12
    law, b = compare.position_factor(ConstantB(0.05), run.state, a, run.fractions)
    assert isinstance(law, LogRatioLaw) and law.B == 0.05 and np.all(b == 1.0)


def test_a_step_in_B_keeps_the_local_balance():
    """Two classes, uniform shear and D, B three times larger in the upper half. At the
    steady state every face balances percolation against diffusion: c_i w_p,i = D dc_i/dz
    for both classes is d ln(c_1/c_2)/dzeta = Gamma g(zeta) S_12 (the continuum equation,
    with the solver's own Gamma g including b(z)). On the grid the ratio of the two sides is
    1 to 1.2e-4 at 400 cells (measured 1.08e-4; 4.3e-4 at 200: second order), and the
    slopes above and below the step are in the ratio 3 to 1e-4 (measured 5.6e-5)."""
    from fipy_seg.geometries.chute import steady
    from fipy_seg.physics.percolation import LogRatioLaw

    p, a = _layer()
    b = np.where(p.zeta < -0.5, 1.0, 3.0)
    errors = []
    for cells in (200, 400):
        problem, _ = compare.model_problem(p, a, LogRatioLaw(0.05), segregation=b, cells=cells)
        phi = steady(problem).phi
        faces = -1.0 + np.arange(1, cells) / cells
        slope = np.diff(np.log(phi[0] / phi[1])) * cells
        balance = problem.Gamma * problem.profile.shear(faces) * problem.s[0, 1]
        errors.append(float(np.abs(slope / balance - 1.0).max()))
    assert errors[1] < 1.2e-4
    assert errors[0] / errors[1] == pytest.approx(4.0, rel=0.05)
    below, above = (faces > -0.9) & (faces < -0.6), (faces > -0.4) & (faces < -0.1)
    assert slope[above].mean() / slope[below].mean() == pytest.approx(3.0, abs=1e-4)
    assert phi[0].max() > 0.95 and phi[0].min() < 1e-3           # a strongly segregated layer


def test_the_model_from_well_mixed_follows_a_depth_dependent_D():
    """D falling linearly from 3e-6 at the base to 0.75e-6 m^2/s at the surface, two
    classes, B = 0.2, averaged over 2-8 s from well mixed: the stretched-coordinate chute of
    model_transient against an independent method-of-lines solve of
    dc/dt + d(c w)/dz = d(D dc/dz)/dz on the physical grid (central fluxes, 400 cells,
    scipy BDF; 3.5e-5 from its own 800-cell solution): concentrations within 4e-4
    (measured 2.8e-4 at the transient's 400 cells)."""
    import scipy.sparse as sp
    from scipy.integrate import solve_ivp

    from fipy_seg.physics.percolation import LogRatioLaw

    delta, B, window = 0.012, 0.2, (2.0, 8.0)
    p, a = _layer(window=window)
    p.D = 3e-6 * (1.0 - 0.75 * p.z / delta)
    model = compare.model_transient(p, a, LogRatioLaw(B), diffusion=p.D)
    cells = 400
    h = delta / cells
    centres, faces = (np.arange(cells) + 0.5) * h, np.arange(1, cells) * h
    d_face = 3e-6 * (1.0 - 0.75 * faces / delta)
    w = 40.0 * B * a.min() * np.log(a[0] / a[1])               # gammadot S_12 [m/s]

    def rate(t, y):
        c = y.reshape(2, cells)
        cf = 0.5 * (c[:, 1:] + c[:, :-1])
        flux = np.array([w, -w])[:, None] * cf[0] * cf[1] - d_face * np.diff(c, axis=1) / h
        div = np.zeros_like(c)
        div[:, :-1] += flux
        div[:, 1:] -= flux
        return (-div / h).ravel()

    band = sp.diags([1.0, 1.0, 1.0], [-1, 0, 1], shape=(cells, cells))
    times = np.linspace(*window, 7)
    sol = solve_ivp(rate, (0.0, window[1]), np.full(2 * cells, 0.5), method="BDF",
                    t_eval=times, jac_sparsity=sp.bmat([[band, band], [band, band]]),
                    rtol=1e-9, atol=1e-12)
    mean = sol.y.reshape(2, cells, -1).mean(axis=2)
    reference = np.array([np.interp(p.z, centres, row) for row in mean])
    assert np.abs(model - reference).max() < 4e-4
    assert reference[0].max() - reference[0].min() > 0.5          # it did segregate


def test_state_dependent_laws_as_a_factor_of_position():
    """On the validation record's state: TrewhelaPressure with E = 0 factorises into its
    (R - 1) table times b(z) proportional to 1 / (C rho g d0 + p) (closed form at the mixture's
    mean diameter, to 1e-12; measured 6e-16); JingInertial does not (its drag couples I and
    the size ratio), and is refused with the residual."""
    from fipy_seg.dem.crossfit import Run
    from fipy_seg.physics.closures import JingInertial, TrewhelaPressure
    from fipy_seg.physics.percolation import TabulatedLaw

    with np.load(RECORD / "profiles.npz") as data:
        run = Run.from_setup("validation/dem", preset("validation")[0],
                             Profiles.from_arrays(data))
    a, g, d0 = run.diameters, run.state.gravity, run.d0
    law, b = compare.position_factor(TrewhelaPressure(2500.0, B=0.2, C=0.3, E=0.0),
                                     run.state, a, run.fractions)
    scale = 1.0 / (0.3 * 2500.0 * g * d0 + run.state.pressure)
    np.testing.assert_allclose(b, scale / scale.mean(), rtol=1e-12)
    ratio = a[:, None] / a[None, :]
    table = np.sign(ratio - 1) * (np.maximum(ratio, 1 / ratio) - 1) * 0.2 * 2500.0 * g * d0**2
    assert isinstance(law, TabulatedLaw)
    np.testing.assert_allclose(law.table, table * scale.mean(), rtol=1e-12, atol=1e-18)
    with pytest.raises(ValueError, match=r"JingInertial: S\(z\) is not one table times a "
                                         r"factor of position .*relative residual 0.27"):
        compare.position_factor(JingInertial(kinematic=0.0), run.state, a, run.fractions)


def test_closure_fits_recover_the_laws_of_a_model_steady_state():
    """The model's steady state with a known closure, measured as a DEM would (zero drift,
    the percolation velocity from D dc/dz / c): the constant-B fit returns B, the pressure
    fit Trewhela's B and C, the B(I) fit the table at its own points, and the
    depth-by-depth B(z) the step of a two-valued B, each to the finite differences of the
    slabs (120 across the layer; tolerances measured, below)."""
    from fipy_seg.dem import crossfit
    from fipy_seg.physics.closures import TabulatedB, TrewhelaPressure
    from fipy_seg.physics.percolation import LogRatioLaw

    p, a = _layer(delta=0.02, a=(1e-3, 1.5e-3, 2e-3))
    run = _run(p, a)
    truth = TrewhelaPressure(2500.0, B=0.2, C=0.3, E=0.0)
    law, b = compare.position_factor(truth, run.state, a, run.fractions)
    run = _run(_measured(p, a, law, run.on_slabs(b)), a)
    fit = crossfit.fit_trewhela(run).coefficients
    assert fit["B"] == pytest.approx(0.2, rel=0.03)              # measured 2.3 %
    assert fit["C"] == pytest.approx(0.3, rel=1e-3)              # measured 0.05 %

    p, a = _layer(delta=0.02, a=(1e-3, 1.5e-3, 2e-3))
    run = _run(p, a)
    table = TabulatedB([0.05, 0.5], [0.2, 0.05], interpolation="linear")
    law, b = compare.position_factor(table, run.state, a, run.fractions)
    run = _run(_measured(p, a, law, run.on_slabs(b)), a)
    fitted = crossfit.fit_tabulated(run).segregation
    error = fitted.B / table.value(fitted.inertial_numbers) - 1.0
    # measured 1.1 %; the last group spans I = 0.4-2.8, over which B(I) bends (10 %)
    assert np.abs(error[:-1]).max() < 0.012 and abs(error[-1]) < 0.11

    p, a = _layer(delta=0.02, a=(1e-3, 1.5e-3, 2e-3))
    step = np.where(p.zeta < -0.5, 1.0, 3.0)
    run = _run(_measured(p, a, LogRatioLaw(0.02), step), a)
    assert crossfit.fit_constant(run).coefficients["B"] == pytest.approx(
        0.02 * (1 + 3) / 2, rel=0.02)                         # both halves alike; 1.2 %
    depth = crossfit.depth_profile(run)
    clear = np.abs(depth.band_zeta + 0.5) > 0.15
    expect = np.where(depth.band_zeta < -0.5, 0.02, 0.06)[clear]
    np.testing.assert_allclose(depth.band_B[clear], expect, rtol=2e-3)     # measured 1.6e-3


@pytest.mark.dem
def test_tiny_preset_end_to_end(tmp_path):
    if shutil.which("liggghts") is None:
        if os.environ.get("FIPY_SEG_REQUIRE_LIGGGHTS"):
            pytest.fail("FIPY_SEG_REQUIRE_LIGGGHTS is set but liggghts is not installed")
        pytest.skip("LIGGGHTS not installed (apt-get install -y --no-install-recommends "
                    "liggghts)")
    out = tmp_path / "tiny"
    cmd = [sys.executable, "-m", "fipy_seg.apps.cli", "dem", "chute", "--preset", "tiny",
           "--out", str(out), "--no-progress"]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["engine"].startswith("LIGGGHTS") and summary["grains"] == 1450
    cal = summary["calibration"]
    assert 0 < cal["B"] < 1 and cal["B_error"] > 0
    assert 0.02 < cal["D_coefficient"] < 0.1       # the known scaling, about 0.04
    assert summary["model_calibrated"]["L1_max"] < summary["model_no_fitting"]["L1_max"]
    with np.load(out / "profiles.npz") as data:
        assert data["c"].shape == data["drift"].shape and data["c"].shape[0] == 2
        for key in ("z", "phi", "u", "gammadot", "D"):
            assert data[key].shape == data["z"].shape
    assert (out / "compare.png").stat().st_size > 30_000
    # the run resumes: nothing is simulated again, the analysis is the same
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0
    assert json.loads((out / "summary.json").read_text())["calibration"]["B"] == cal["B"]
    # a changed input in the same folder is refused
    bad = subprocess.run(cmd + ["--set", "angle=25.0"], capture_output=True, text=True)
    assert bad.returncode == 2 and "other inputs" in bad.stderr


def test_a_run_recorded_before_an_input_existed_resumes_only_at_its_default():
    """setup.json written before ``densities`` was an input (the key absent) names the same
    run as a setup with no densities, and not one with other densities or another angle."""
    setup, _ = preset("paper")
    old = setup.to_dict()
    old.pop("densities")
    assert same_inputs(old, setup)
    assert not same_inputs(old, preset("paper", angle=25.0)[0])
    dense = preset("paper", densities=(2500.0,) * 9 + (5000.0,))[0]
    assert not same_inputs(old, dense) and same_inputs(dense.to_dict(), dense)


def test_presets_are_valid_and_changes_apply():
    s, window = preset("validation")
    assert s.particles >= 5000 and s.n == 3 and window == (20.0, 40.0)
    assert preset("tiny", angle=25.0)[0].angle == 25.0
    with pytest.raises(ValueError, match="preset must be one of"):
        preset("huge")


def test_inertial_number_of_a_uniform_layer():
    """Uniform packing phi and shear, slabs tiling the layer from its base to its surface:
    p(z) = rho g cos(theta) phi (top - z) at the slab centres (the weight of the grains
    above, half of the slab's own: exact for slabs of constant phi), so
    I = gammadot d / sqrt(g cos(theta) phi (top - z)) (closed form, to round-off)."""
    p, a = _model_profiles(gamma_dot=40.0)
    p.c = np.tile(np.array([[0.0], [1.0], [0.0]]), (1, p.z.size))      # all 2 mm grains
    g = 9.81 * np.cos(np.radians(24.0))
    np.testing.assert_allclose(p.pressure(2500.0, 24.0), 2500.0 * g * 0.6 * (p.top - p.z),
                               rtol=1e-12)
    expect = 40.0 * 2e-3 / np.sqrt(g * 0.6 * (p.top - p.z))
    np.testing.assert_allclose(p.inertial_number(a, 2500.0, 24.0), expect, rtol=1e-12)
    np.testing.assert_allclose(p.inertial_number(a, 2500.0, 24.0, 1e-3), expect / 2,
                               rtol=1e-12)


def test_a_chute_at_rest_is_reported_not_fitted():
    """Below its flow threshold a chute stops: nothing shears, and the analysis says so
    instead of fitting a law to noise."""
    from fipy_seg.dem.pipeline import analyse

    p, a = _model_profiles()
    p.u = np.zeros_like(p.u)
    p.gammadot = np.full_like(p.gammadot, np.nan)
    setup, _ = preset("tiny", angle=22.0)
    with pytest.raises(RuntimeError, match="did not flow.*22 degrees.*raise the angle"):
        analyse(setup, p)


# -- the recorded validation run (validation/dem/) -----------------------------------------

ROOT = Path(__file__).resolve().parents[1]
RECORD = ROOT / "validation" / "dem"


def test_the_recorded_decks_are_what_the_package_writes():
    """Reproducibility: the validation preset's decks, written today, are the recorded ones
    (the run can be redone with ``fipy-seg dem chute --preset validation``)."""
    setup, _ = preset("validation")
    recorded = json.loads((RECORD / "run" / "setup.json").read_text())["setup"]
    assert ChuteSetup.from_dict(recorded).to_dict() == setup.to_dict()
    assert setup_deck(setup, "restart/stage0.restart") == \
        (RECORD / "run" / "decks" / "setup.in").read_text()
    assert chunk_deck(setup, "restart/chunk_0001.restart", "restart/chunk_0002.restart",
                      "frames/chunk_0002/frame_*.dump", setup.chunk_time) == \
        (RECORD / "run" / "decks" / "chunk_0002.in").read_text()


def test_the_recorded_analysis_is_reproduced_from_the_recorded_profiles():
    """The fits and model distances of summary.json, recomputed from profiles.npz (the
    window-averaged DEM profiles) by today's analysis: equal to round-off; and every
    closure's L1 as the cross table (closures.json) has it for this run."""
    from fipy_seg.dem.pipeline import analyse

    summary = json.loads((RECORD / "summary.json").read_text())
    with np.load(RECORD / "profiles.npz") as data:
        profiles = Profiles.from_arrays(data, frames=summary["frames_averaged"])
    setup, _ = preset("validation")
    entries, _ = analyse(setup, profiles, "validation/dem")
    assert entries["calibration"]["B"] == pytest.approx(summary["calibration"]["B"], rel=1e-9)
    assert entries["calibration"]["D_coefficient"] == pytest.approx(
        summary["calibration"]["D_coefficient"], rel=1e-9)
    for model in ("model_no_fitting", "model_calibrated"):
        assert entries[model]["L1_max"] == pytest.approx(summary[model]["L1_max"], rel=1e-6)
    _as_in_the_cross_table(entries["closures"], "validation/dem")
    # what docs/dem.md reports
    assert summary["calibration"]["B"] == pytest.approx(0.0168, abs=5e-5)
    assert summary["calibration"]["D_coefficient"] == pytest.approx(0.0396, abs=5e-5)


def test_the_recorded_closures_are_the_fits_on_the_recorded_runs():
    """The closures a new run is judged against (presets.RECORDED_CLOSURES) are what the
    fits give today on the recorded runs' profiles and on the study's table, not copies that
    drift from them; each constant B is its summary's calibrated B (the same estimator)."""
    from fipy_seg.dem import crossfit
    from fipy_seg.dem.presets import RECORDED_CLOSURES

    for record in RECORDED_CLOSURES:
        if record["closure"] == "constant B":
            folder = ROOT / record["fitted_on"]
            fit = crossfit.fit_constant(crossfit.Run.load(folder)).coefficients
            summary = json.loads((folder / "summary.json").read_text())
            assert record["B"] == pytest.approx(fit["B"], rel=1e-12)
            assert record["B"] == pytest.approx(summary["calibration"]["B"], rel=1e-12)
            assert record["D_coefficient"] == pytest.approx(fit["D_coefficient"], rel=1e-12)
        else:
            fit = crossfit.study_closure(RECORD / "study" / "study.csv").coefficients
            assert {k: record[k] for k in ("I", "B", "D_coefficient")} == \
                {k: fit[k] for k in ("I", "B", "D_coefficient")}


CLOSURES = json.loads((RECORD / "closures.json").read_text())
"""The cross table of the recorded runs (python -m fipy_seg.dem.crossfit, docs/dem.md)."""


def _as_in_the_cross_table(rows, name):
    """Each closures-table row of the run ``name`` equals the cross table's entry for the
    same closure, fitted on the same run (steady to 1e-6, the adaptive transient to
    1e-4), and is a prediction exactly where it was fitted elsewhere."""
    table = {(r["closure"], r["fitted_on"]): r for r in CLOSURES["cross_table"]
             if r["evaluated_on"] == name}
    for row in rows:
        entry = table[(row["closure"], row["fitted_on"])]
        assert row["l1_max"] == pytest.approx(entry["l1_max"], rel=1e-6)
        assert row["l1_max_transient"] == pytest.approx(entry["l1_max_transient"], rel=1e-4)
        assert row["prediction"] == entry["prediction"] == (row["fitted_on"] != name)


def test_the_cross_table_fits_are_reproduced():
    """Every closure of closures.json, fitted again today on its run's profiles, has the
    recorded coefficients (to 1e-9: the pressure fit's bounded search stops at 1e-4 in
    log10 C, the same search every time)."""
    from fipy_seg.dem import crossfit

    runs = {name: crossfit.Run.load(ROOT / name) for name in CLOSURES["runs"]}
    fits = {(fit(run).name, name): fit(run).coefficients
            for name, run in runs.items() for fit in crossfit.FAMILIES.values()}
    recorded = [c for c in CLOSURES["closures"] if c["fitted_on"] in runs]
    assert len(recorded) == len(fits) == 3 * len(runs)
    for closure in recorded:
        fit = fits[(closure["closure"], closure["fitted_on"])]
        for key, value in fit.items():
            np.testing.assert_allclose(closure[key], value, rtol=1e-9)


def test_the_cross_table_entry_point(tmp_path, capsys):
    """``python -m fipy_seg.dem.crossfit RUN --study CSV`` on the validation record alone:
    every family fitted on it and judged on it (so no prediction), the paper's closure
    and the study's (predictions), the table printed, the record and the figure written."""
    from fipy_seg.dem import crossfit

    out, figure = tmp_path / "closures.json", tmp_path / "closures.png"
    assert crossfit.main([str(RECORD), "--study", str(RECORD / "study" / "study.csv"),
                          "--out", str(out), "--figure", str(figure)]) == 0
    record = json.loads(out.read_text())
    assert [r["prediction"] for r in record["cross_table"]] == [True, False, False, False,
                                                                True]
    assert {r["closure"] for r in record["ranking"]} == {"paper (B = 0.26, the DEM's D)",
                                                         "B(I) of the study"}
    depth = record["runs"][str(RECORD)]["depth_by_depth"]
    assert len(depth["B"]) == len(depth["pressure_Pa"]) == len(depth["inertial_number"]) > 50
    assert figure.stat().st_size > 50_000
    text = capsys.readouterr().out
    assert "Trewhela p (E = 0)" in text and "mean over 1 predictions" in text


PAPER_RECORDS = sorted(p.parent for p in (RECORD / "paper").glob("**/summary.json"))


@pytest.mark.parametrize("folder", PAPER_RECORDS, ids=[p.name for p in PAPER_RECORDS])
def test_the_paper_chute_records_are_reproduced(folder):
    """Each run of the paper's chute (validation/dem/paper/): its decks are what the package
    writes for its recorded set-up (the paper preset with the changes its setup.json holds),
    and its summary is recomputed from its profiles.npz by today's analysis: the kinematics
    (to 1e-9), the paper closure's steady L1 as summary.json records it (1e-6), and every
    closure's L1 as the cross table (closures.json) has it for this run."""
    from fipy_seg.dem.pipeline import analyse

    recorded = json.loads((folder / "run" / "setup.json").read_text())["setup"]
    setup = ChuteSetup.from_dict(recorded)
    paper, _ = preset("paper")
    assert (setup.angle, setup.depth, setup.sidewall_friction, setup.base) == \
        (paper.angle, paper.depth, paper.sidewall_friction, paper.base)
    assert setup_deck(setup, "restart/stage0.restart") == \
        (folder / "run" / "decks" / "setup.in").read_text()
    summary = json.loads((folder / "summary.json").read_text())
    with np.load(folder / "profiles.npz") as data:
        profiles = Profiles.from_arrays(data, frames=summary["frames_averaged"])
    name = folder.relative_to(ROOT).as_posix()
    entries, _ = analyse(setup, profiles, name)
    for key in ("surface_velocity_m_s", "shear_rate_1_s", "diffusivity_m2_s"):
        assert entries[key] == pytest.approx(summary[key], rel=1e-9)
    new, old = entries["closures"][0], summary["closures"][0]
    assert new["closure"] == old["closure"] and new["l1_max"] == pytest.approx(
        old["l1_max"], rel=1e-6)
    _as_in_the_cross_table(entries["closures"], name)
    assert summary["grains"] == setup.particles and len(summary["window_s"]) == 2


def test_a_closure_knows_the_runs_it_was_fitted_on_whatever_their_spelling(monkeypatch):
    """A closure judged on a run it was fitted on predicts nothing: named by an absolute
    path, by a relative one, or listed among a study's runs, the run is recognised (the
    comparison was of the folder strings, so an absolute --out made a self-fit a
    prediction); another run is not."""
    from fipy_seg.dem.crossfit import Run, closure_from_record, fit_constant, study_closure
    from fipy_seg.dem.presets import RECORDED_CLOSURES

    monkeypatch.chdir(ROOT)
    absolute, relative = Run.load(RECORD), Run.load("validation/dem")
    other = Run.load(RECORD / "paper")
    fitted = fit_constant(relative)
    assert fitted.fitted_to(absolute) and fitted.fitted_to(relative)
    assert not fitted.fitted_to(other)
    recorded = closure_from_record(RECORDED_CLOSURES[0], absolute.density)
    assert RECORDED_CLOSURES[0]["fitted_on"] == "validation/dem"
    assert recorded.fitted_to(absolute) and not recorded.fitted_to(other)
    study = study_closure(RECORD / "study" / "study.csv")
    assert len(study.runs) >= 2 and all(Path(r).parent == RECORD / "study" for r in study.runs)
    assert not study.fitted_to(absolute)
