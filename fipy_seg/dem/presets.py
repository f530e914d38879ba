"""Named DEM set-ups: ``tiny`` (a smoke test of the whole loop in about a minute),
``validation`` (the recorded validation run, about an hour on one core) and ``paper`` (the
chute of the paper's section 3.2 and figure 2, about an hour and a half on one core).

All are periodic chutes of glass spheres (density 2500 kg/m^3) with the paper's contact
model: linear spring-dashpot, binary collision time 1e-3 s, restitution 0.8, grain-grain
friction 0.4. ``paper`` adds what its section 3.2 states: 28 degrees, a bed 6.2 cm deep,
frictional sidewalls 1.76 cm apart (grain-wall friction 0.1), a base of a stationary regular
packing of 1.0-1.5 mm spheres, and the truncated log-normal by volume (sigma 0.3, median
d0 = 2 mm, 1-4 mm) in 10 equal-width bins; periodic over 4 cm downslope, 60 s of flow averaged
over 30-60 s.
"""

from __future__ import annotations

from typing import Any

from fipy_seg.dem.deck import ChuteSetup
from fipy_seg.physics.sizes import bin_distribution, discrete, lognormal

PRESETS: dict[str, dict[str, Any]] = {
    "tiny": dict(diameters=(1e-3, 2e-3), fractions=(0.5, 0.5), depth=0.01, box=(0.015, 0.015),
                 angle=26.0, settle_time=0.3, flow_time=3.0, chunk_time=1.0,
                 dump_interval=0.02, window=(1.5, 3.0)),
    "validation": dict(diameters=(1e-3, 2e-3, 3e-3), fractions=(1 / 3, 1 / 3, 1 / 3),
                       depth=0.025, box=(0.03, 0.03), angle=24.0, settle_time=0.5,
                       flow_time=40.0, chunk_time=1.0, dump_interval=0.02,
                       window=(20.0, 40.0)),
    "paper": dict(lognormal=dict(sigma=0.3, median=2e-3, bins=10, a_min=1e-3, a_max=4e-3),
                  depth=0.062, box=(0.04, 0.0176), angle=28.0, sidewall_friction=0.1,
                  base="lattice", base_size_range=(1.0e-3, 1.5e-3), settle_time=1.0,
                  flow_time=60.0, chunk_time=1.0, dump_interval=0.02, window=(30.0, 60.0)),
}
"""Inputs of each preset; ``window`` is the averaging window [s of flow]."""

RECORDED_CLOSURES = [
    dict(closure="constant B", fitted_on="validation/dem",
         B=0.016766960072444534, D_coefficient=0.032865196556384736),
    dict(closure="constant B", fitted_on="validation/dem/paper",
         B=0.09004219958049844, D_coefficient=0.06153695777550542),
    dict(closure="constant B", fitted_on="validation/dem/paper/friction_0.2",
         B=0.07152044106303018, D_coefficient=0.05857964907173879),
    dict(closure="B(I) of the study",
         fitted_on="validation/dem/study (steady runs a26_stiff, a24, a26, a28)",
         I=[0.248, 0.262, 0.413, 0.656], B=[0.091, 0.091, 0.0634, 0.0385],
         D_coefficient=0.0391),
]
"""Closures fitted on recorded DEM runs (``validation/dem/closures.json``, written by
:mod:`fipy_seg.dem.crossfit`: eq. 2.3 with one B and D = C gammadot d0^2, per run, and B(I)
through the bidisperse study), which a new run is compared with: each is judged on a run it
was not fitted on. They are the two families that predicted best across the recorded runs
(docs/dem.md); :func:`fipy_seg.dem.crossfit.closure_from_record` builds each."""


def preset(name: str, **changes: Any) -> tuple[ChuteSetup, tuple[float, float]]:
    """(set-up, averaging window) of a preset, with ``changes`` to any of its inputs or to
    :class:`~fipy_seg.dem.deck.ChuteSetup`'s other fields.

    A preset gives its mixture as ``diameters`` (in metres) and volume ``fractions`` or as a
    ``lognormal`` by volume (``sigma``, ``median`` in metres, ``bins`` of equal width on
    ``a_min`` to ``a_max`` in metres)."""
    if name not in PRESETS:
        raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {name!r}")
    values = {**PRESETS[name], **changes}
    window = tuple(values.pop("window"))
    if "lognormal" in values:
        spec = dict(values.pop("lognormal"))
        classes = bin_distribution(lognormal(sigma=spec["sigma"], median=spec["median"]),
                                   spec["bins"], spec["a_min"], spec["a_max"])
    else:
        classes = discrete(values.pop("diameters"), values.pop("fractions"))
    return ChuteSetup(classes, **values), window
