"""Keep numba's on-disk cache of the plant consistent with its sources.

numba re-validates a cached function only against its own file's time stamp, not against the
compiled functions and global constants (parameter indices) it pulls in from other modules. A
fingerprint of all plant sources (and of the compiled functions of ``dbc`` that the kernels call:
``_CALLEES``) is kept next to the cache; when it changes, the plant's cache files are removed so
every kernel recompiles once.
"""

from __future__ import annotations

from pathlib import Path

from dbc.jitcache import ensure_fresh

_DIR = Path(__file__).parent

# compiled functions and constants of other packages that the plant's kernels call or freeze
# (and so hold in their cache): the packer and its CRC table
_CALLEES = (_DIR.parent / "dbc" / "compiled.py", _DIR.parent / "dbc" / "e2e.py")


def ensure_fresh_cache() -> None:
    """Remove stale plant cache files (once per process): :func:`dbc.jitcache.ensure_fresh`
    over every plant source, the subpackages' kernels too, and :data:`_CALLEES`."""
    ensure_fresh("plant", _DIR, [*sorted(_DIR.rglob("*.py")), *_CALLEES])
