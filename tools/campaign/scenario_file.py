"""Write a scenario document back as a TOML scenario file that ``ehpv run`` loads as it was.

Scenario documents hold tables of scalars and two-number lists, nested override tables and
``[[fault]]`` arrays of tables: this writes exactly that subset of TOML 1.0. Floats go out as
``repr`` (shortest round-trip text), so a run written here replays bit for bit.
"""

from __future__ import annotations

import json
import math
import re
from typing import Any

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE.match(k) else json.dumps(k)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string: JSON's escapes are TOML's
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _table(lines: list[str], header: str | None, table: dict[str, Any], array: bool) -> None:
    scalars = {k: v for k, v in table.items() if not isinstance(v, dict) and not _is_aot(v)}
    if header is not None:
        lines.append("")
        lines.append(f"[[{header}]]" if array else f"[{header}]")
    lines.extend(f"{_key(k)} = {_value(v)}" for k, v in scalars.items())
    for k, v in table.items():
        sub = _key(k) if header is None else f"{header}.{_key(k)}"
        if isinstance(v, dict):
            _table(lines, sub, v, False)
        elif _is_aot(v):
            for item in v:
                _table(lines, sub, item, True)


def _is_aot(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def scenario_toml(doc: dict[str, Any], comment: str = "") -> str:
    """TOML text of scenario document ``doc`` (``comment`` lines first, each after a ``#``)."""
    lines = [f"# {c}" if c else "#" for c in comment.splitlines()] if comment else []
    _table(lines, None, doc, False)
    return "\n".join(lines).lstrip("\n") + "\n"
