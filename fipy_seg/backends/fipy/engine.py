"""The FiPy engine of the transients: the chute and the fed layers on FiPy meshes.

The reference path for the numpy engine (:mod:`fipy_seg.stepping.trbdf2`) and the route to MPI:
the same discretisation assembled as FiPy terms
(:class:`~fipy_seg.backends.fipy.terms.SegregationProblem`),
marched by implicit Euler with sweeps (:func:`fipy_seg.backends.fipy.stepper.march`). Under
``mpirun`` with
FiPy's PETSc suite the layer meshes are partitioned (along z) and every array here is built
from the local mesh's own cells and faces.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fipy_seg.backends.fipy.compat import face_areas
from fipy_seg.backends.fipy.stepper import MarchReport, march
from fipy_seg.backends.fipy.suite import fp, solver_suite
from fipy_seg.backends.fipy.terms import SegregationProblem
from fipy_seg.physics.kinematics import ChuteProfile
from fipy_seg.physics.sizes import SizeClasses
from fipy_seg.stepping.settings import MarchSettings, is_output_time


def _diagnostics(rep: MarchReport, problem: SegregationProblem) -> dict[str, Any]:
    return {"engine": "fipy", "steps": rep.steps, "rejected_steps": rep.rejected,
            "sweeps": rep.sweeps, "max_sweeps_per_step": rep.max_sweeps_used,
            "final_rate": rep.rate, "steady": rep.steady, "time": rep.time,
            "solver_suite": solver_suite(), "ranks": problem.ranks}


def run_chute_fipy(classes: SizeClasses, s: NDArray, prof: ChuteProfile, params: dict,
                   weight: NDArray, t_end: float | None, steady_tol: float | None,
                   settings: MarchSettings):
    """A chute transient on FiPy: (phi, diagnostics, times, frames)."""
    cells, gamma = params["cells"], params["Gamma"]
    mesh = fp.Grid1D(nx=cells, dx=1.0 / cells) + ((-1.0,),)
    shear = gamma * prof.shear(np.asarray(mesh.faceCenters)[0])
    initial = np.repeat(classes.fractions[:, None], cells, axis=1)
    transient = 1.0 if np.all(weight == 1.0) else weight
    problem = SegregationProblem(mesh, s, initial, shear, 1.0, transient=transient,
                                 fitted=params["fitted"], shared=params["method"] == "krylov")
    rep = march(problem, t_end, steady_tol, settings, key={"kind": "chute", **params})
    return problem.global_values, _diagnostics(rep, problem), rep.times, rep.frames


class _LayerMesh:
    """A layer geometry (a :class:`fipy_seg.geometries.fed_layer.LayerGeometry`) on a FiPy mesh:
    face
    velocities, shear, inlet source and base sink, all from the (local) mesh's own cells and
    faces."""

    def __init__(self, geom: Any) -> None:
        self.geom = geom
        origin = np.array([[float(geom.edges[0])], [-geom.delta]])
        # A translated FiPy mesh (mesh + vector) forgets its partition under MPI (its global
        # cell count becomes the rank's own), so no mesh here is translated: the cone's grid
        # is built at its origin (the cylindrical volumes need the true radius), the planar
        # heap's at (0, 0), and ``shift`` carries its coordinates to the geometry's.
        if geom.kind == "cone":
            self.mesh = fp.CylindricalGrid2D(dr=geom.widths, dz=geom.heights, nr=geom.nx,
                                             nz=geom.nz, origin=tuple(map(tuple, origin)))
            self.shift = np.zeros((2, 1))
        else:
            self.mesh = fp.Grid2D(dx=geom.widths, dy=geom.heights, nx=geom.nx, ny=geom.nz)
            self.shift = origin
        s, z = self.cell_centres
        self.column = np.clip(np.searchsorted(geom.edges, s) - 1, 0, geom.nx - 1)
        self.row = self._row(z)
        self.volume = np.asarray(self.mesh.cellVolumes)
        self.widths = geom.widths[self.column]

    @property
    def cell_centres(self) -> NDArray:
        """(s, z) of the local cells in the geometry's coordinates [m]."""
        return np.asarray(self.mesh.cellCenters) + self.shift

    @property
    def face_centres(self) -> NDArray:
        """(s, z) of the local faces in the geometry's coordinates [m]."""
        return np.asarray(self.mesh.faceCenters) + self.shift

    def _row(self, z: NDArray) -> NDArray:
        """Row of each point strictly inside a row (cell centres, faces along the flow)."""
        return np.clip(np.searchsorted(self.geom.z_edges, z) - 1, 0, self.geom.nz - 1)

    def face_velocity(self, rate: float) -> NDArray:
        """Face-normal velocities (2, faces): the face's flux (a difference of Psi) over its
        area, so the discrete flow is divergence-free cell by cell."""
        g = self.geom
        sf, zf = self.face_centres
        along = np.abs(np.asarray(self.mesh.faceNormals)[0]) > 0.5
        flux = np.empty(sf.size)
        row = self._row(zf[along])
        flux[along] = (g.psi(sf[along], g.z_edges[row + 1], rate)
                       - g.psi(sf[along], g.z_edges[row], rate))
        col = np.clip(np.searchsorted(g.edges, sf[~along]) - 1, 0, g.nx - 1)
        left, right = g.edges[col], g.edges[col + 1]
        flux[~along] = -(g.psi(right, zf[~along], rate) - g.psi(left, zf[~along], rate))
        vel = np.zeros((2, sf.size))
        area = face_areas(self.mesh)
        vel[0, along] = flux[along] / area[along]
        vel[1, ~along] = flux[~along] / area[~along]
        return vel

    def shear(self, rate: float) -> NDArray:
        sf, zf = self.face_centres
        return self.geom.shear_at(sf, zf, rate)

    def source(self, feed: NDArray, rate: float) -> NDArray:
        """Inlet source per class (n, local cells) [1/s]: the inflow through the inlet face
        of each first-column cell over its volume, times the feed."""
        g = self.geom
        ze = g.z_edges
        inflow = (g.psi(g.edges[0], ze[self.row + 1], rate)
                  - g.psi(g.edges[0], ze[self.row], rate)) / self.volume
        out = np.zeros((len(feed), self.volume.size))
        inlet = self.column == 0
        out[:, inlet] = np.outer(feed, inflow[inlet])
        return out

    def sink(self, rate: float) -> NDArray:
        """Base outflow rate per unit volume (local cells,) [1/s]."""
        g = self.geom
        left, right = g.edges[self.column], g.edges[self.column + 1]
        out = (g.psi(right, -g.delta, rate) - g.psi(left, -g.delta, rate)) / self.volume
        return np.where(self.row == 0, out, 0.0)


def run_layer_fipy(geom: Any, classes: SizeClasses, s: NDArray, D: float,
                   initial: NDArray, feed: Callable[[float], NDArray],
                   rate: Callable[[float], float], time_dependent: bool, fitted: bool,
                   along: str, t_end: float | None, steady_tol: float | None,
                   settings: MarchSettings, key: dict,
                   on_output: Callable[[float, NDArray], None]):
    """A fed layer's transient on FiPy: (phi (n, nz, nx), diagnostics, times, frames,
    deposited layers)."""
    lm = _LayerMesh(geom)
    r0 = rate(0.0)
    problem = SegregationProblem(lm.mesh, s, initial, lm.shear(r0), D,
                                 velocity=lm.face_velocity(r0), widths=lm.widths,
                                 sink=lm.sink(r0), source=lm.source(feed(0.0), r0),
                                 fitted=fitted, along=along)
    state = {"feed": feed(0.0), "rate": r0, "fed": np.zeros(classes.n), "t": 0.0}

    def forcing(t: float) -> None:
        f, r = feed(t), rate(t)
        if r != state["rate"]:
            problem.set_velocity(lm.face_velocity(r), update=False)
            problem.set_sink(lm.sink(r))
            problem.set_shear(lm.shear(r), update=False)
        if r != state["rate"] or not np.array_equal(f, state["feed"]):
            problem.set_source(lm.source(f, r))
        state.update(feed=f, rate=r)

    bed: dict[str, Any] = {"layers": [], "start": 0.0, "layer": np.zeros((classes.n, geom.nx)),
                           "deposited": np.zeros(classes.n)}

    def on_step(t: float, dt: float, values: NDArray) -> None:
        # implicit Euler: what left in a step is dt times the outflow of the new state
        bottom = values.reshape(classes.n, geom.nz, geom.nx)[:, 0, :]
        out = dt * bottom * (geom.psi(geom.edges[1:], -geom.delta, state["rate"])
                             - geom.psi(geom.edges[:-1], -geom.delta, state["rate"]))
        bed["layer"] += out
        bed["deposited"] += out.sum(axis=1)
        state["fed"] += dt * state["rate"] * geom.inflow_total() * state["feed"]
        if is_output_time(t, t_end, settings):
            bed["layers"].append((bed["start"], t, bed["layer"].copy()))
            bed["start"], bed["layer"] = t, np.zeros_like(bed["layer"])

    rep = march(problem, t_end, steady_tol, settings,
                forcing=forcing if time_dependent else None, key=key, on_output=on_output,
                on_step=on_step)
    if bed["layer"].any():
        bed["layers"].append((bed["start"], rep.time, bed["layer"]))
    diagnostics = _diagnostics(rep, problem)
    diagnostics.update(fed_volume=state["fed"].tolist(),
                       deposited_volume=bed["deposited"].tolist())
    y = problem.global_values.reshape(classes.n, geom.nz, geom.nx)
    return y, diagnostics, rep.times, rep.frames, bed["layers"]
