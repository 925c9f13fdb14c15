"""Keep numba's on-disk cache of the plant consistent with its sources.

numba re-validates a cached function only against its own file's time stamp, not against the
compiled functions and global constants (parameter indices) it pulls in from other modules. A
fingerprint of all plant sources (and of the compiled functions of ``dbc`` that the kernels call:
``_CALLEES``) is kept next to the cache; when it changes, the plant's cache files are removed so
every kernel recompiles once.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

_DIR = Path(__file__).parent
_DONE = False


# compiled functions of other packages that the plant's kernels call (and so hold in their cache)
_CALLEES = (_DIR.parent / "dbc" / "compiled.py",)


def _fingerprint() -> str:
    h = hashlib.sha1()
    for f in sorted(_DIR.rglob("*.py")):  # the subpackages' kernels too
        h.update(f.relative_to(_DIR).as_posix().encode())
        h.update(f.read_bytes())
    for f in _CALLEES:
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def ensure_fresh_cache() -> None:
    """Remove stale plant cache files (once per process)."""
    global _DONE
    if _DONE:
        return
    _DONE = True
    env = os.environ.get("NUMBA_CACHE_DIR")
    cache = Path(env) if env else None
    cache_dir = _DIR / "__pycache__" if cache is None else cache
    try:
        fp = _fingerprint()
        stamp = cache_dir / "plant_jit_stamp.txt"
        if stamp.exists() and stamp.read_text().strip() == fp:
            return
        cache_dir.mkdir(parents=True, exist_ok=True)
        # numba keeps each subpackage's cache in that subpackage's own __pycache__
        root = _DIR if cache is None else cache
        for pattern in ("*.nbi", "*.nbc"):
            for f in root.rglob(pattern):
                if cache is None or "plant" in str(f):
                    f.unlink(missing_ok=True)
        stamp.write_text(fp)
    except OSError:
        pass  # read-only install: numba falls back to its own checks
