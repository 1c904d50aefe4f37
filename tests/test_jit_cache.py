"""numba's cache key covers every module with a kernel, so no compiled code outlives its source."""

from __future__ import annotations

from pathlib import Path

from runtime.jit_cache import jit_sources, source_hash

ROOT = Path(__file__).resolve().parent.parent


def test_every_kernel_module_is_in_the_key():
    names = {str(p.relative_to(ROOT)) for p in jit_sources()}
    for module in ("gateway/ems/step.py", "gateway/ems/online.py", "gateway/ems/wear.py",
                   "plant_emulator/model/plant_step.py", "plant_emulator/model/ageing_thermal.py",
                   "vehicle/ageing.py", "vehicle/lookup.py", "gateway/simulator/loop.py"):
        assert module in names, module


def test_a_new_or_edited_kernel_module_changes_the_key(tmp_path):
    pkg = tmp_path / "gateway" / "ems"
    pkg.mkdir(parents=True)
    (pkg / "plain.py").write_text("x = 1\n")
    before = source_hash(tmp_path)
    (pkg / "plain.py").write_text("x = 2\n")  # no kernel: not part of the key
    assert source_hash(tmp_path) == before
    (pkg / "fresh.py").write_text("from numba import njit\n")
    added = source_hash(tmp_path)
    assert added != before
    (pkg / "fresh.py").write_text("from numba import njit\n# edited\n")
    assert source_hash(tmp_path) != added
