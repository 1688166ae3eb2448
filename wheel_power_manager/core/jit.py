"""Compiled per-wheel kernels: one typed wrapper around ``numba.njit``.

Why compiled code: the control cycle works on 4-32 wheels.  On these arrays one numpy call
costs 1-4 µs of fixed overhead and a Python float operation ~50 ns, so a cycle written either
way spends most of its time in the interpreter (1.5 ms for 8 wheels, against a budget of a
few hundred µs).  A numba kernel runs the same per-wheel loop as machine code; calling it
costs under 1 µs.

Rules every kernel follows (they are what makes the compiled form safe to swap in):

- Eager compilation from an explicit signature, cached on disk (``cache=True``): the
  compile happens at import (a few seconds the first time, then ~50 ms per kernel from the
  cache), never inside a control cycle.
- ``fastmath`` stays off: it lets LLVM assume there is no NaN or inf, and the callers rely on
  NaN propagating so that their finiteness checks catch bad input.
- ``error_model="numpy"``: a division by zero gives inf/NaN (as numpy does) instead of raising
  inside compiled code; the callers check finiteness of every result they use.
- Array arguments are ``float64[:]`` (any stride), so a slice or a column can be passed.

``NUMBA_DISABLE_JIT=1`` runs every kernel as the plain Python it is written in (slow, but
debuggable and visible to coverage).

Where the compiled code is kept: numba checks a cached kernel only against the hash of the
file that defines it.  A kernel that calls a kernel from another module keeps the callee's old
machine code after that module changes (an upgrade, or an edit).  So the cache directory is
keyed by a digest of every module of the package that defines kernels (and the numba
version): any change to one of them starts a fresh cache.  It lives in the package's
``__pycache__`` when that is writable, else in ``~/.cache/wheel_power_manager``; a
``NUMBA_CACHE_DIR`` set by the user is used as the base instead.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar, cast

import numba

F = TypeVar("F", bound=Callable[..., object])

_PACKAGE_DIR = Path(__file__).resolve().parent.parent


def source_digest(package_dir: Path = _PACKAGE_DIR) -> str:
    """Digest of every module under ``package_dir`` that defines kernels (path and content)
    and of numba's version: equal digests mean a cached kernel was compiled from the same
    code, its callees in other modules included."""
    h = hashlib.sha256(numba.__version__.encode())
    for path in sorted(package_dir.rglob("*.py")):
        text = path.read_bytes()
        if b"@kernel(" in text:
            h.update(str(path.relative_to(package_dir)).encode())
            h.update(text)
    return h.hexdigest()[:16]


def _writable(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
    except OSError:
        return False
    return True


def _use_versioned_cache() -> None:
    tag = f"wpm-{source_digest()}"
    user = os.environ.get("NUMBA_CACHE_DIR", "")
    if Path(user).name == tag:  # set by this function in a parent process
        return
    bases = [Path(user)] if user else [_PACKAGE_DIR / "__pycache__",
                                       Path.home() / ".cache" / "wheel_power_manager"]
    for base in bases:
        fresh = not (base / tag).exists()
        if _writable(base / tag):
            # numba re-reads its configuration from the environment when that changes, so
            # the environment is set too (child processes then share the same directory)
            os.environ["NUMBA_CACHE_DIR"] = str(base / tag)
            setattr(numba.config, "CACHE_DIR", str(base / tag))  # noqa: B010 (untyped module attr)
            if fresh:
                prune_caches(base, keep=tag)
            return


#: a cache directory of other sources not used for this long is removed (seconds)
STALE_CACHE_S = 24 * 3600.0


def prune_caches(base: Path, keep: str, *, older_than_s: float = STALE_CACHE_S) -> list[Path]:
    """Remove the ``wpm-*`` cache directories under ``base`` but ``keep`` that were not
    written for ``older_than_s``: each upgrade (or edit) of the kernels starts a fresh
    directory of ~11 MB, and nothing reads an old one again.  A recent one is kept (another
    process may still run that code); what cannot be removed is left.  The removed ones."""
    removed: list[Path] = []
    now = time.time()
    try:
        candidates = [d for d in base.iterdir() if d.name.startswith("wpm-") and d.name != keep
                      and d.is_dir()]
    except OSError:
        return removed
    for d in candidates:
        try:
            newest = max([d.stat().st_mtime, *(f.stat().st_mtime for f in d.iterdir())])
        except OSError:
            continue
        if now - newest > older_than_s:
            shutil.rmtree(d, ignore_errors=True)
            if not d.exists():
                removed.append(d)
    return removed


_use_versioned_cache()


def kernel(signature: str) -> Callable[[F], F]:
    """Compile ``fn`` for ``signature`` (numba's string form) at import, cached on disk."""

    def wrap(fn: F) -> F:
        compiled = numba.njit(signature, cache=True, nogil=True, error_model="numpy")(fn)
        return cast(F, compiled)

    return wrap
