"""Where Numba caches chuteflow's compiled kernels.

Numba's ``cache=True`` checks only the file a function is defined in: a kernel in
``engine/cpu.py`` built from ``measure/deposits.py`` or ``model.py`` would be loaded stale after
either changed, with their old constants baked in (its documented limits of caching). So the
cache lives in a folder keyed by a hash of every chuteflow source file: any change compiles
afresh. ``NUMBA_CACHE_DIR``, where set, is left alone."""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

KEEP = 4  # cache folders of other source versions kept (most recent first)


def source_hash(root: Path) -> str:
    h = hashlib.sha1()
    for p in sorted(root.rglob("*.py")):
        h.update(p.relative_to(root).as_posix().encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def use_source_keyed_cache() -> Path | None:
    """Point Numba's cache at ``~/.cache/chuteflow/numba-<hash>`` (``XDG_CACHE_HOME``
    respected); None, and Numba's own default, where that cannot be written."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return None
    import numba

    root = Path(__file__).resolve().parent
    home = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "chuteflow"
    path = home / f"numba-{source_hash(root)}"
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError:
        return None
    numba.config.CACHE_DIR = str(path)
    old = sorted((p for p in home.glob("numba-*") if p != path),
                 key=lambda p: p.stat().st_mtime, reverse=True)  # fmt: skip
    for p in old[KEEP:]:
        shutil.rmtree(p, ignore_errors=True)  # Numba tolerates a cache gone under it
    return path
