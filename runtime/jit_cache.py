"""Point numba's on-disk cache at a directory keyed by a hash of every compiled module.

numba invalidates a cached function when its own file changes, but not when a function it
calls from another file changes (the simulator loop inlines the EMS and plant steps). A
cache directory per source hash makes a stale kernel impossible. Must run before numba is
imported; ``gateway/__init__.py``, ``plant_emulator/__init__.py`` and ``vehicle/__init__.py``
call it. A cache dir
set by the user (NUMBA_CACHE_DIR) is respected.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

_ROOT = Path(__file__).resolve().parent.parent
_JIT_SOURCES = (
    "gateway/ems/equations.py",
    "gateway/ems/step.py",
    "gateway/ems/online.py",
    "plant_emulator/model/plant_step.py",
    "vehicle/lookup.py",
    "gateway/simulator/loop.py",
)
_JIT_GLOBS = ("gateway/simulator/dp*.py",)


def source_hash() -> str:
    h = hashlib.sha256()
    files = [_ROOT / p for p in _JIT_SOURCES]
    for pattern in _JIT_GLOBS:
        files.extend(sorted(_ROOT.glob(pattern)))
    for path in files:
        try:
            h.update(path.read_bytes())
        except OSError:
            continue
    return h.hexdigest()[:16]


def configure() -> None:
    if "NUMBA_CACHE_DIR" in os.environ:
        return
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    os.environ["NUMBA_CACHE_DIR"] = str(base / "series-hybrid-hil" / "numba" / source_hash())
