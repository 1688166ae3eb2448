"""The kernel cache is keyed by the kernel sources: a change to any module that defines
kernels must give a new cache directory (numba itself only checks the defining file, so a
caller would keep a stale copy of a changed callee)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from wheel_power_manager.core import jit


def _tree(root: Path, callee: str) -> Path:
    pkg = root / "pkg"
    pkg.mkdir()
    (pkg / "a.py").write_text('@kernel("float64(float64)")\ndef f(x):\n    return x\n')
    (pkg / "b.py").write_text(callee)
    (pkg / "plain.py").write_text("X = 1\n")
    return pkg


def test_digest_follows_every_kernel_module_and_only_those(tmp_path: Path) -> None:
    pkg = _tree(tmp_path, '@kernel("float64(float64)")\ndef g(x):\n    return x + 1.0\n')
    first = jit.source_digest(pkg)
    (pkg / "plain.py").write_text("X = 2\n")  # no kernel in it: same cache
    assert jit.source_digest(pkg) == first
    (pkg / "b.py").write_text('@kernel("float64(float64)")\ndef g(x):\n    return x + 2.0\n')
    assert jit.source_digest(pkg) != first  # a callee changed: a fresh cache


def test_the_package_uses_a_versioned_cache_directory_and_children_share_it() -> None:
    tag = f"wpm-{jit.source_digest()}"
    assert Path(os.environ["NUMBA_CACHE_DIR"]).name == tag
    out = subprocess.run(
        [sys.executable, "-c", "import os, wheel_power_manager.core.jit, numba; "
         "print(os.environ['NUMBA_CACHE_DIR']); print(numba.config.CACHE_DIR)"],
        capture_output=True, text=True, check=True, env=dict(os.environ)).stdout.split()
    assert out == [os.environ["NUMBA_CACHE_DIR"]] * 2


def test_old_cache_directories_of_other_sources_are_pruned(tmp_path: Path) -> None:
    keep, old, recent = (tmp_path / f"wpm-{k}" for k in ("keep", "old", "recent"))
    for d in (keep, old, recent):
        d.mkdir()
        (d / "f.nbc").write_bytes(b"x")
    (tmp_path / "other").mkdir()  # not a cache directory
    day = time.time() - 2 * 24 * 3600
    for path in (keep, keep / "f.nbc", old, old / "f.nbc"):
        os.utime(path, (day, day))
    assert jit.prune_caches(tmp_path, keep=keep.name) == [old]
    assert keep.exists() and recent.exists() and not old.exists()
    assert (tmp_path / "other").exists()
