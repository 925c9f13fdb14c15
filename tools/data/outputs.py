"""The one output policy of every command that writes a file or a report folder.

1. Checked before any work starts (:func:`check_file`, :func:`check_folder`): the folder
   exists, is a folder (not a regular file, not under one), is writable (a probe file is created
   and removed there, which also catches read-only mounts and ``/sys``); an existing file or a
   non-empty folder is refused unless ``force``; a figure's suffix is one matplotlib writes.
2. Written through a unique temporary file in the target's folder (:func:`tempfile.mkstemp`),
   then renamed over the target in one step (:func:`os.replace`, atomic on POSIX): an
   interrupted or failed write (``ENOSPC``, Ctrl-C) leaves the target as it was and no
   temporary file behind; a user's own ``name.tmp`` is never touched.
3. Permissions: ``mkstemp`` makes files 0600; a new file gets ``0666 & ~umask`` as ``open``
   would give it, a forced overwrite keeps the mode of the file it replaces.
4. A report folder is complete or says it is not (:func:`report_folder`): an ``INCOMPLETE``
   marker is written first and removed last, so a folder holding it was interrupted.

Strict JSON (:func:`dumps`): NaN and infinities become ``null`` (a metric that is undefined,
e.g. R^2 of a constant channel), and ``json.dumps(allow_nan=False)`` guarantees the document
is RFC 8259 JSON.
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import stat
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from dbc.errors import DataError

INCOMPLETE = "INCOMPLETE"  # marker file of a report folder being written
# what matplotlib's Agg, PDF, SVG and PS backends write
FIGURE_SUFFIXES = (
    ".png",
    ".pdf",
    ".svg",
    ".svgz",
    ".eps",
    ".ps",
    ".jpg",
    ".jpeg",
    ".tif",
    ".tiff",
    ".webp",
    ".gif",
    ".avif",
    ".pgf",
    ".raw",
    ".rgba",
)


def umask() -> int:
    """The process's umask, read without changing it (Linux: /proc/self/status)."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    old = os.umask(0o022)  # elsewhere: set and restore (not thread-safe, done once per file)
    os.umask(old)
    return old


def _why(exc: OSError) -> str:
    return exc.strerror or exc.__class__.__name__


def _probe(folder: Path, what: str, target: Path) -> None:
    """Create and remove a file in ``folder``: the one test of writability that is exact."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".ehpv-probe-", dir=folder)
    except OSError as exc:
        raise DataError(
            f"{target}: cannot write in {folder} ({_why(exc)}); expected a writable {what}"
        ) from None
    os.close(fd)
    os.unlink(probe)


def _check_parent(path: Path, what: str) -> None:
    parent = path.parent if str(path.parent) else Path(".")
    for p in (parent, *parent.parents):
        if p.exists() and not p.is_dir():
            raise DataError(f"{path}: {p} is a file, not a folder; expected a {what} in a folder")
    if not parent.is_dir():
        raise DataError(f"{path}: folder {parent} does not exist; expected an existing folder")
    _probe(parent, "folder", path)


def check_file(
    path: str | os.PathLike, force: bool = False, what: str = "output file", suffixes=None
) -> Path:
    """Refuse an output file that cannot or must not be written; return it as a Path."""
    path = Path(path)
    if suffixes is not None and path.suffix.lower() not in suffixes:
        raise DataError(
            f"{path}: unknown suffix {path.suffix!r}; expected a {what} ending in "
            + ", ".join(suffixes)
        )
    if path.is_dir():
        raise DataError(f"{path}: is a folder; expected a {what}")
    _check_parent(path, what)
    if path.exists() or path.is_symlink():
        if not force:
            raise DataError(f"{path}: exists; expected a new {what} (use --force to overwrite)")
        if not path.is_file():
            raise DataError(f"{path}: exists and is not a regular file; expected a {what}")
    return path


def check_figure(path: str | os.PathLike, force: bool = False) -> Path:
    """:func:`check_file` for a matplotlib figure (``--plot``)."""
    return check_file(path, force, "figure file", FIGURE_SUFFIXES)


def check_folder(path: str | os.PathLike, force: bool = False, what: str = "report folder") -> Path:
    """Refuse an output folder that is a file, unwritable, or not empty (unless ``force``)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise DataError(f"{path}: exists and is not a folder; expected a {what}")
    if path.is_dir():
        if any(path.iterdir()) and not force:
            raise DataError(f"{path}: not empty; expected a new {what} (use --force)")
        _probe(path, what, path)
    else:
        _check_parent(path, what)
    return path


def _mode_for(path: Path) -> int:
    try:
        return stat.S_IMODE(path.stat().st_mode)  # a forced overwrite keeps the file's mode
    except OSError:
        return 0o666 & ~umask()


@contextlib.contextmanager
def atomic_path(
    path: str | os.PathLike,
    force: bool = False,
    what: str = "output file",
    keep_partial: bool = False,
):
    """Yield a temporary path in the target's folder; rename it over ``path`` on success.

    The temporary name ends in the target's suffix (writers choose their format by it). On
    any exception, Ctrl-C included, the temporary file is removed and the target is unchanged
    - unless ``keep_partial`` (a recording: what was recorded until the error is data too), in
    which case it is renamed into place all the same and the exception goes on.
    """
    path = check_file(path, force, what)
    suffix = "".join(path.suffixes[-2:]) if path.suffix == ".gz" else path.suffix
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=suffix, dir=path.parent)
    except OSError as exc:
        raise DataError(f"{path}: cannot write ({_why(exc)}); expected a writable {what}") from None
    os.close(fd)
    try:
        try:
            yield Path(tmp)
        except BaseException:
            if keep_partial and os.path.getsize(tmp) > 0:
                os.chmod(tmp, _mode_for(path))
                os.replace(tmp, path)
            raise
        os.chmod(tmp, _mode_for(path))
        os.replace(tmp, path)
    except OSError as exc:
        raise DataError(f"{path}: cannot write ({_why(exc)}); nothing was written") from None
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


def write_bytes(path: str | os.PathLike, payload: bytes, force: bool = False) -> Path:
    """Write ``payload`` to ``path`` by the policy (temporary file, fsync, atomic rename)."""
    with atomic_path(path, force) as tmp, open(tmp, "wb") as f:
        f.write(payload)
        f.flush()
        os.fsync(f.fileno())
    return Path(path)


def write_text(path: str | os.PathLike, text: str, force: bool = False) -> Path:
    """:func:`write_bytes` of UTF-8 text."""
    return write_bytes(path, text.encode("utf-8"), force)


def write_with(
    path: str | os.PathLike, writer: Callable[[Path], Any], force: bool = False, what: str = ""
) -> Path:
    """Let ``writer(tmp_path)`` write (a library's save function), then rename it into place."""
    with atomic_path(path, force, what or "output file") as tmp:
        writer(tmp)
    return Path(path)


def save_figure(fig, path: str | os.PathLike, force: bool = False, **kw) -> Path:
    """``fig.savefig`` by the policy; the format is the target's suffix."""
    path = check_figure(path, force)
    fmt = path.suffix.lower().lstrip(".")
    return write_with(path, lambda tmp: fig.savefig(tmp, format=fmt, **kw), force, "figure file")


def write_json(path: str | os.PathLike, payload: object, force: bool = False) -> Path:
    """Strict JSON (see :func:`dumps`) by the policy."""
    return write_text(path, dumps(payload, indent=2) + "\n", force)


@contextlib.contextmanager
def report_folder(path: str | os.PathLike, force: bool = False) -> Iterator[Path]:
    """Create (or, with ``force``, reuse) a report folder that is complete or marked incomplete.

    ``INCOMPLETE`` is written before anything else and removed only when the body finished;
    an interrupted report (Ctrl-C, error, kill) keeps it, naming what happened when it can.
    """
    path = check_folder(path, force)
    path.mkdir(parents=True, exist_ok=True)
    marker = path / INCOMPLETE
    write_text(marker, "this report was started but not finished\n", force=True)
    try:
        yield path
    except BaseException as exc:
        with contextlib.suppress(OSError, DataError):
            write_text(marker, f"this report was interrupted: {type(exc).__name__}\n", True)
        raise
    marker.unlink()


def refuse_fifo(path: str | os.PathLike, what: str) -> Path:
    """Refuse an input that is not a regular file (a FIFO or device would block or never end)."""
    path = Path(path)
    try:
        st = path.stat()
    except OSError as exc:
        if exc.errno == errno.ENOENT:
            raise DataError(f"{path}: no such file; expected {what}") from None
        raise DataError(f"{path}: cannot read ({_why(exc)}); expected {what}") from None
    if not stat.S_ISREG(st.st_mode):
        kind = "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file (FIFO or device)"
        raise DataError(f"{path}: {kind}; expected {what}")
    return path


def strict(obj: Any) -> Any:
    """``obj`` with NaN/inf floats as None and numpy scalars/arrays as Python values."""
    if isinstance(obj, dict):
        return {str(k) if not isinstance(k, str) else k: strict(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [strict(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return strict(obj.tolist())
    if isinstance(obj, bool | np.bool_):
        return bool(obj)
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def dumps(obj: Any, **kw) -> str:
    """RFC 8259 JSON of ``obj``: undefined numbers (NaN, inf) as ``null``, never ``NaN``."""
    return json.dumps(strict(obj), allow_nan=False, **kw)
