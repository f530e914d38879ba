"""Strong-scaling benchmark of the FiPy heap transient: serial SciPy, then PETSc on 1..N ranks.

    python -m fipy_seg.apps.scaling [--ranks 1 2] [--nx 200] [--nz 40] [--classes 3]
                               [--t-end 0.3] [--python PATH] [--csv out/scaling.csv]

Each row runs the same bounded-heap transient (figure 1 heap, ``classes`` glass sizes from 1
to 3 mm in equal parts, from a well-mixed layer to ``t_end`` seconds, on ``nx`` x ``nz``
uniform cells so that the cell count is what the table says) in a fresh process:
the serial SciPy suite (the default path) with this Python, and the PETSc suite under
``mpirun -np R`` with the parallel Python (:func:`fipy_seg.mpirun.mpi_python`). The table
gives the solve's wall time (imports and start-up excluded), the speed-up and efficiency
against PETSc on one rank, and the largest deposit difference from the serial run, which
should stay at the solver tolerance.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from fipy_seg.base.paper import FIGURE1_HEAP


def _worker(args) -> None:
    """Run one transient and write its timing and deposit to ``args.json`` (root only)."""
    from fipy_seg.backends.fipy.parallel import is_root
    from fipy_seg.geometries import heap

    diameters = np.geomspace(1e-3, 3e-3, args.classes)
    start = time.perf_counter()
    feed = np.full(args.classes, 1 / args.classes)
    result = heap.solve_transient(diameters, feed, **FIGURE1_HEAP,
                                  t_end=args.t_end, nx=args.nx, nz=args.nz, dt_max=5.0,
                                  grading="uniform", engine="fipy", progress=False)
    wall = time.perf_counter() - start
    if is_root():
        d = result.diagnostics
        Path(args.json).write_text(json.dumps({
            "suite": d["solver_suite"], "ranks": d["ranks"], "wall_s": wall,
            "steps": d["steps"], "sweeps": d["sweeps"], "deposit": result.deposit.tolist()}))


def _run(command: list[str], env: dict | None, args) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "row.json"
        worker = ["-m", "fipy_seg.apps.scaling", "--worker", "--json", str(out), "--nx",
                  str(args.nx), "--nz", str(args.nz), "--classes", str(args.classes),
                  "--t-end", str(args.t_end)]
        run = subprocess.run(command + worker, env=env, capture_output=True, text=True)
        if run.returncode != 0 or not out.exists():
            raise RuntimeError(f"{' '.join(command)} failed:\n{run.stderr[-2000:]}")
        return json.loads(out.read_text())


def run(ranks: Sequence[int], args) -> list[dict]:
    """Measure every row; print the table; write the CSV. Returns the rows."""
    import os

    from fipy_seg.apps.mpirun import launcher

    rows = [_run([sys.executable], dict(os.environ, FIPY_SOLVERS="scipy"), args)]
    for r in ranks:
        command, env = launcher(r, args.python)
        rows.append(_run(command, env, args))
    serial = np.array(rows[0]["deposit"])
    base = next((row["wall_s"] for row in rows[1:] if row["ranks"] == 1), None)
    cells = args.nx * args.nz
    print(f"heap transient, {args.nx} x {args.nz} cells, {args.classes} classes, "
          f"t_end = {args.t_end:g} s")
    head = ("suite", "ranks", "cells/rank", "steps", "sweeps", "wall s", "speed-up",
            "efficiency", "max |d deposit|")
    print(" | ".join(f"{h:>10s}" for h in head))
    for row in rows:
        row["speedup"] = base / row["wall_s"] if base and row["suite"] != "scipy" else None
        row["efficiency"] = row["speedup"] / row["ranks"] if row["speedup"] else None
        row["max_deposit_diff"] = float(np.abs(np.array(row["deposit"]) - serial).max())
        cols = (row["suite"], str(row["ranks"]), str(cells // row["ranks"]), str(row["steps"]),
                str(row["sweeps"]), f"{row['wall_s']:.1f}",
                "-" if row["speedup"] is None else f"{row['speedup']:.2f}",
                "-" if row["efficiency"] is None else f"{row['efficiency']:.2f}",
                f"{row['max_deposit_diff']:.1e}")
        print(" | ".join(f"{c:>10s}" for c in cols))
    if args.csv:
        path = Path(args.csv)
        path.parent.mkdir(parents=True, exist_ok=True)
        keys = ("suite", "ranks", "steps", "sweeps", "wall_s", "speedup", "efficiency",
                "max_deposit_diff")
        with open(path, "w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(("nx", "nz", "classes", "t_end") + keys)
            for row in rows:
                writer.writerow((args.nx, args.nz, args.classes, args.t_end)
                                + tuple(row[k] for k in keys))
        print(f"wrote {path}")
    return rows


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m fipy_seg.apps.scaling", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ranks", type=int, nargs="+", default=[1, 2], help="MPI rank counts")
    p.add_argument("--nx", type=int, default=200, help="cells along the layer")
    p.add_argument("--nz", type=int, default=40, help="cells across the layer")
    p.add_argument("--classes", type=int, default=3, help="size classes (1 to 3 mm)")
    p.add_argument("--t-end", type=float, default=0.3, help="simulated time [s]")
    p.add_argument("--python", help="Python of the parallel environment (default: found)")
    p.add_argument("--csv", default="out/scaling.csv", help="CSV output ('' for none)")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--json", help=argparse.SUPPRESS)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.worker:
        _worker(args)
        return 0
    for name in ("nx", "nz"):
        if getattr(args, name) < 4:
            parser().error(f"--{name} must be >= 4")
    if args.classes < 2 or args.t_end <= 0 or min(args.ranks) < 1:
        parser().error("need --classes >= 2, --t-end > 0 and --ranks >= 1")
    try:
        run(args.ranks, args)
    except (LookupError, RuntimeError) as err:
        print(f"scaling: error: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
