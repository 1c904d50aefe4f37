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
# Every module of these packages that mentions numba is part of the key: a hand-kept list
# went stale twice (a new kernel module served old compiled code after edits).
_PACKAGES = ("dbc", "runtime", "vehicle", "gateway", "plant_emulator", "dashboards")
_MARKERS = (b"njit", b"numba")


def jit_sources(root: Path = _ROOT) -> list[Path]:
    """The project's modules that define or call compiled kernels, in a stable order."""
    found = []
    for package in _PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            try:
                text = path.read_bytes()
            except OSError:
                continue
            if any(m in text for m in _MARKERS):
                found.append(path)
    return found


def source_hash(root: Path = _ROOT) -> str:
    h = hashlib.sha256()
    for path in jit_sources(root):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def configure() -> None:
    if "NUMBA_CACHE_DIR" in os.environ:
        return
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    os.environ["NUMBA_CACHE_DIR"] = str(base / "series-hybrid-hil" / "numba" / source_hash())
