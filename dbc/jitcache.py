"""Keep numba's on-disk cache of compiled functions consistent with the sources they pull in.

numba re-validates a cached function only against its own file's time stamp, not against the
compiled functions it inlines or calls and the global constants it freezes from other modules.
:func:`ensure_fresh` keeps a fingerprint of every source a group of kernels depends on next to
their cache and, when it changes, removes the group's cache files, so that each of its kernels
recompiles once. The plant's kernels are one group (:mod:`plant.jitcache`), ``dbc``'s
(:mod:`dbc.compiled`, :mod:`dbc.bus.shm_lane`) another (:func:`ensure_fresh_dbc`).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable
from pathlib import Path

_DBC = Path(__file__).parent
_done: set[str] = set()


def fingerprint(root: Path, sources: Iterable[Path]) -> str:
    """SHA-1 over each source's path (relative to ``root`` where it lies below it) and bytes."""
    h = hashlib.sha1()
    for f in sources:
        name = f.relative_to(root).as_posix() if f.is_relative_to(root) else f.name
        h.update(name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def ensure_fresh(
    group: str, root: Path, sources: Iterable[Path], stems: tuple[str, ...] = ()
) -> None:
    """Remove the cache files of the kernel group ``group`` (the package directory ``root``;
    only the modules named in ``stems`` where given, else all below it) when the fingerprint of
    ``sources`` differs from the one stored at the last removal; once a process. A read-only
    install is left to numba's own checks."""
    if group in _done:
        return
    _done.add(group)
    env = os.environ.get("NUMBA_CACHE_DIR")
    cache = Path(env) if env else None
    cache_dir = root / "__pycache__" if cache is None else cache
    try:
        fp = fingerprint(root, sources)
        stamp = cache_dir / f"{group}_jit_stamp.txt"
        if stamp.exists() and stamp.read_text().strip() == fp:
            return
        cache_dir.mkdir(parents=True, exist_ok=True)
        # numba keeps each subpackage's cache in that subpackage's own __pycache__
        base = root if cache is None else cache
        for pattern in ("*.nbi", "*.nbc"):
            for f in base.rglob(pattern):
                if cache is not None and group not in str(f):
                    continue
                if stems and f.name.split(".", 1)[0] not in stems:
                    continue
                f.unlink(missing_ok=True)
        stamp.write_text(fp)
    except OSError:
        pass


def ensure_fresh_dbc() -> None:
    """:func:`ensure_fresh` for ``dbc``'s kernels: the packer and the lane, which freeze the
    CRC table and constants of :mod:`dbc.e2e` and :mod:`dbc.bus.shm` and inline the packer's
    CRC (:func:`dbc.compiled.payload_crc`)."""
    sources = [_DBC / "compiled.py", _DBC / "e2e.py", _DBC / "bus" / "shm.py"]
    sources.append(_DBC / "bus" / "shm_lane.py")
    ensure_fresh("dbc", _DBC, sources, stems=("compiled", "shm_lane"))
