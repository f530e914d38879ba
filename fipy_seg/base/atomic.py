"""Writing files safely: every file is written under a temporary name beside its target and
renamed when complete, so an interrupted or failing write never leaves a truncated file under
the final name; the temporary files of writes killed before they could clean up are removed
by the next write to the same place.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import time
from collections.abc import Iterator
from os import PathLike
from pathlib import Path

STALE_PART_SECONDS = 3600.0
"""A temporary file of an earlier write older than this is left by a killed process."""


def with_suffix(path: str | PathLike, suffix: str) -> Path:
    """``path`` with ``suffix`` appended unless it already ends with it (a name such as
    ``run_Gamma-0.5`` keeps its dots: ``run_Gamma-0.5.vtu``)."""
    path = Path(path)
    return path if path.name.endswith(suffix) else path.with_name(path.name + suffix)


def _clean_stale_parts(path: Path) -> None:
    """Remove temporary files that an interrupted earlier write to ``path`` left behind."""
    now = time.time()
    for part in path.parent.glob(f".{path.name}.*.part"):
        with contextlib.suppress(OSError):
            if now - part.stat().st_mtime > STALE_PART_SECONDS:
                part.unlink()


@contextlib.contextmanager
def atomic_path(path: str | PathLike) -> Iterator[str]:
    """Yield a temporary file name beside ``path``; rename it to ``path`` only on success.

    An interrupted or failing write never leaves a file under the final name; the temporary
    files of writes killed before they could clean up are removed by the next write to the
    same place (once they are :data:`STALE_PART_SECONDS` old, so that a concurrent writer's
    file is left alone).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _clean_stale_parts(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        # mkstemp makes the file private; give it the permissions a plain open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)

