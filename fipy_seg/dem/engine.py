"""Running LIGGGHTS: finding the engine, chaining restart chunks, progress, resuming.

:func:`run_chute` runs a :class:`~fipy_seg.dem.deck.ChuteSetup` in a folder, one rank
(``liggghts -in deck``; several runs side by side use the cores better than ranks in one
small box), as a set-up stage and ``setup.chunks`` flow chunks, each started from the
previous restart file. After each chunk its dumps become one compact NPZ of frames and the
text dumps are removed, so a run can be stopped at any time and resumed where the last
finished chunk ended. The folder holds::

    setup.json                 the inputs (a resumed run must have the same) and the engine
    decks/*.in                 every deck, as run
    logs/*.log                 LIGGGHTS' screen output per stage
    restart/*.restart          the set-up state and the latest chunk's state
    frames/chunk_0001.npz ...  the frames of each flow chunk (:class:`~fipy_seg.dem.frames.Frames`)
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

from tqdm.auto import tqdm

from fipy_seg.dem.deck import ChuteSetup, chunk_deck, setup_deck
from fipy_seg.dem.frames import Frames

ENGINE_ENV = "FIPY_SEG_LIGGGHTS"
"""Environment variable naming the LIGGGHTS executable (default: ``liggghts`` on PATH)."""

INSTALL_HINT = ("install it with: apt-get install -y --no-install-recommends liggghts "
                "(Debian/Ubuntu), or set FIPY_SEG_LIGGGHTS to its path")


class EngineNotFound(RuntimeError):
    """LIGGGHTS is not installed (or not where ``FIPY_SEG_LIGGGHTS`` says)."""


class EngineFailed(RuntimeError):
    """A LIGGGHTS stage exited with an error; the message holds the end of its log."""


def find_liggghts(executable: str | PathLike | None = None) -> str:
    """Path of the LIGGGHTS executable: ``executable``, else ``$FIPY_SEG_LIGGGHTS``, else
    ``liggghts`` on PATH. :class:`EngineNotFound` (with the install command) if none."""
    name = executable or os.environ.get(ENGINE_ENV) or "liggghts"
    path = shutil.which(str(name))
    if path is None:
        raise EngineNotFound(f"LIGGGHTS ({name}) not found; {INSTALL_HINT}")
    return path


def engine_version(executable: str | PathLike | None = None) -> str:
    """The version line LIGGGHTS prints, e.g. ``LIGGGHTS-PUBLIC 3.8.0``."""
    exe = find_liggghts(executable)
    # "-log none": otherwise LIGGGHTS leaves a log.liggghts in the working directory
    out = subprocess.run([exe, "-log", "none", "-h"], capture_output=True, text=True,
                         timeout=60).stdout
    match = re.search(r"Version\s+([^,)]+)", out)
    return match.group(1).strip() if match else "unknown"


_THERMO = re.compile(r"^\s*(\d+)\s+(\d+)\s+(\S+)\s+(\S+)\s+(\S+)\s*$")


@dataclass
class ChuteRun:
    """A run folder: the inputs, the engine version and the finished flow chunks."""

    folder: Path
    setup: ChuteSetup
    engine: str

    def chunk_files(self) -> list[Path]:
        """Frame files of the finished chunks, in order (consecutive from the first)."""
        files = []
        for k in range(1, self.setup.chunks + 1):
            path = self.folder / "frames" / f"chunk_{k:04d}.npz"
            if not path.exists():
                break
            files.append(path)
        return files

    def frames(self) -> Frames:
        """Every frame of the finished chunks, in time order."""
        files = self.chunk_files()
        if not files:
            raise ValueError(f"{self.folder}: no finished flow chunk yet")
        return Frames.concatenate([Frames.load(f) for f in files])

    @property
    def flow_time(self) -> float:
        """Flow time covered by the finished chunks [s]."""
        return min(len(self.chunk_files()) * self.setup.chunk_time, self.setup.flow_time)


def open_run(folder: str | PathLike) -> ChuteRun:
    """The run in ``folder`` (written by :func:`run_chute`)."""
    folder = Path(folder)
    try:
        meta = json.loads((folder / "setup.json").read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{folder}: no DEM run here (setup.json missing)") from None
    return ChuteRun(folder, ChuteSetup.from_dict(meta["setup"]), meta["engine"])


def same_inputs(recorded: dict, setup: ChuteSetup) -> bool:
    """Whether a run folder's recorded ``setup.json`` inputs are ``setup``'s.

    The record is read back through :class:`ChuteSetup`, so that a run recorded before an
    input existed still resumes when that input keeps its default.
    """
    def plain(data: dict) -> dict:
        return json.loads(json.dumps(data))
    return plain(ChuteSetup.from_dict(recorded).to_dict()) == plain(setup.to_dict())


def run_chute(setup: ChuteSetup, folder: str | PathLike, progress: bool | None = None,
              resume: bool = True, executable: str | PathLike | None = None) -> ChuteRun:
    """Run (or resume) a periodic-chute DEM in ``folder``; returns the finished run.

    Parameters
    ----------
    setup : ChuteSetup
        What to simulate.
    folder : path
        Run folder (created). A folder holding another setup is refused (``ValueError``).
    progress : bool or None
        Progress bar over simulated time; None shows it only on a terminal.
    resume : bool
        Continue after the last finished chunk (default); False starts over.
    executable : path, optional
        LIGGGHTS executable (default :func:`find_liggghts`).
    """
    exe = find_liggghts(executable)
    folder = Path(folder)
    meta_path = folder / "setup.json"
    if meta_path.exists() and resume:
        if not same_inputs(json.loads(meta_path.read_text())["setup"], setup):
            raise ValueError(f"{folder} holds a run with other inputs; choose another folder "
                             "or pass resume=False to start over")
    elif folder.exists() and not resume:
        for sub in ("frames", "restart", "decks", "logs"):
            shutil.rmtree(folder / sub, ignore_errors=True)
    for sub in ("frames", "restart", "decks", "logs"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    meta_path.write_text(json.dumps({"setup": setup.to_dict(),
                                     "engine": engine_version(exe)}, indent=1))
    run = open_run(folder)
    done = len(run.chunk_files())
    total = setup.settle_time + setup.flow_time
    bar = tqdm(total=round(total, 6), unit="s", desc=f"DEM {folder.name}", leave=False,
               disable=None if progress is None else not progress,
               bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} s simulated [{elapsed}<{remaining}]")
    stage0 = folder / "restart" / "stage0.restart"
    try:
        if not stage0.exists():
            _stage(exe, folder, "setup", setup_deck(setup, "restart/stage0.restart"), bar,
                   setup, 0.0)
        bar.n = round(setup.settle_time + done * setup.chunk_time, 6)
        bar.refresh()
        for k in range(done + 1, setup.chunks + 1):
            seconds = min(setup.chunk_time, setup.flow_time - (k - 1) * setup.chunk_time)
            previous = "restart/stage0.restart" if k == 1 else f"restart/chunk_{k - 1:04d}.restart"
            dumps = folder / "frames" / f"chunk_{k:04d}"
            shutil.rmtree(dumps, ignore_errors=True)
            dumps.mkdir()
            deck = chunk_deck(setup, previous, f"restart/chunk_{k:04d}.restart",
                              f"frames/chunk_{k:04d}/frame_*.dump", seconds)
            _stage(exe, folder, f"chunk_{k:04d}", deck, bar, setup,
                   setup.settle_time + (k - 1) * setup.chunk_time)
            Frames.from_dumps(sorted(dumps.glob("frame_*.dump")), setup.dt).save(
                folder / "frames" / f"chunk_{k:04d}.npz")
            shutil.rmtree(dumps)
            if k > 1:
                (folder / "restart" / f"chunk_{k - 1:04d}.restart").unlink(missing_ok=True)
    finally:
        bar.close()
    return run


def _stage(exe: str, folder: Path, name: str, deck: str, bar, setup: ChuteSetup,
           t0: float) -> None:
    """Run one deck in ``folder``, streaming its log and advancing the bar."""
    deck_path = folder / "decks" / f"{name}.in"
    deck_path.write_text(deck)
    log_path = folder / "logs" / f"{name}.log"
    start_step = None
    with open(log_path, "w") as log, subprocess.Popen(
            [exe, "-in", str(deck_path.relative_to(folder)), "-log", "none"], cwd=folder,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) as proc:
        try:
            for line in proc.stdout:
                log.write(line)
                match = _THERMO.match(line)
                if match and name != "setup":
                    step = int(match.group(1))
                    start_step = step if start_step is None else start_step
                    bar.n = round(t0 + (step - start_step) * setup.dt, 6)
                    bar.set_postfix(u_mean=f"{float(match.group(4)):.3f} m/s", refresh=False)
                    bar.refresh()
        except BaseException:
            # interrupted (Ctrl-C, a signal): leave no engine running behind
            proc.kill()
            raise
        code = proc.wait()
    text = log_path.read_text()
    if code != 0 or "ERROR" in text:
        tail = "\n".join(text.splitlines()[-15:])
        raise EngineFailed(f"LIGGGHTS stage {name} failed (exit {code}); "
                           f"end of {log_path}:\n{tail}")
    if name == "setup":
        bar.n = round(setup.settle_time, 6)
        bar.refresh()
