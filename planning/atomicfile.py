"""Atomic file writes: a file that is always complete, whatever stops the writer.

Used by the plan files (:mod:`planning.planfile`) and by the mission layer (the run
journal's state file, the run report, the lamp-hours file). Standard library only: it
imports nothing of the planner, so importing it (``mission.journal`` does) loads no
solver, no OpenCV, no geometry.
"""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path
from typing import Any


def fsync_dir(folder: Path) -> None:
    """Make a rename in ``folder`` durable (best effort: a folder that cannot be opened
    or synced is left as it is)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_json_atomic(path: Path, doc: dict[str, Any], *, indent: int | None = None) -> None:
    """Write ``doc`` as JSON so that ``path`` is always complete: a temporary file
    (unique per process and thread) is fsync'd and renamed over it, then the folder is
    fsync'd. ``indent`` for files people read (the C encoder is used without it)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    with tmp.open("w", encoding="utf-8") as fh:
        fh.write(json.dumps(doc, indent=indent))
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    fsync_dir(path.parent)
