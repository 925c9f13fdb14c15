"""The result table: one CSV row per run, streamed as runs finish, resumable, sorted at the end.

Floats are written with ``repr`` (the shortest text that reads back to the same float), so the
table carries every figure bit for bit; ``inf`` / ``nan`` as Python writes them. Beside the
table, ``FILE.campaign.json`` holds the campaign's fingerprint and columns: a table is
continued (``--resume``) only by the campaign that started it, never overwritten without
``--force``. A row cut short by an interruption is dropped on resume and its run redone.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

from dbc.errors import DataError
from tools.campaign.spec import Campaign
from tools.data.outputs import write_text


def cell(v: Any) -> str:
    """The CSV text of one value (floats round-trip exactly)."""
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _line(values: list[str]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(values)
    return buf.getvalue()


def _atomic_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename (never half a file):
    the output policy's writer; the table's own checks decided that ``path`` may be replaced."""
    write_text(path, text, force=True)


def meta_path(path: Path) -> Path:
    """The sidecar that names the campaign a table belongs to."""
    return path.with_name(path.name + ".campaign.json")


class ResultTable:
    """Open (new, resumed or forced) result table of campaign ``camp`` at ``path``."""

    def __init__(self, path: str | Path, camp: Campaign, resume: bool, force: bool) -> None:
        self.path = Path(path)
        self.columns = camp.columns
        self.rows: dict[int, str] = {}  # run -> CSV line, as read or written
        meta = {"campaign": camp.name, "fingerprint": camp.fingerprint, "columns": self.columns}
        side = meta_path(self.path)
        if self.path.exists() and not force:
            if not resume:
                raise DataError(
                    f"{self.path}: exists; expected a new results file (--resume continues "
                    "it, --force overwrites it)"
                )
            self._read(side, meta)
        if self.path.is_dir():
            raise DataError(f"{self.path}: is a directory; expected a results file")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.resumed = len(self.rows)
        if not self.rows:
            _atomic_text(side, json.dumps(meta, indent=2) + "\n")
            _atomic_text(self.path, _line(self.columns))
        self._f = self.path.open("a", encoding="utf-8", newline="")

    def _read(self, side: Path, meta: dict) -> None:
        try:
            old = json.loads(side.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            raise DataError(
                f"{self.path}: no readable {side.name} beside it; expected a table this "
                "command wrote (--force starts it anew)"
            ) from None
        if old.get("fingerprint") != meta["fingerprint"] or old.get("columns") != self.columns:
            raise DataError(
                f"{self.path}: written by another campaign ({old.get('campaign')!r} or a "
                "different version of it); expected the same campaign file (--force starts anew)"
            )
        text = self.path.read_text(encoding="utf-8")
        complete = text if text.endswith("\n") else text[: text.rfind("\n") + 1]
        lines = complete.splitlines(keepends=True)
        if not lines or next(csv.reader([lines[0]])) != self.columns:
            raise DataError(f"{self.path}: header is not the campaign's columns")
        for ln in lines[1:]:
            fields = next(csv.reader([ln]))
            if len(fields) != len(self.columns) or not fields[0].isdigit():
                raise DataError(f"{self.path}: malformed row {ln.strip()[:60]!r}")
            self.rows[int(fields[0])] = ln
        if complete != text:  # drop the row an interruption cut short
            _atomic_text(self.path, complete)

    @property
    def done(self) -> set[int]:
        """Runs already in the table."""
        return set(self.rows)

    def append(self, row: dict[str, Any]) -> None:
        """Write one run's row now (flushed: an interruption loses at most the row in flight)."""
        ln = _line([cell(row[c]) for c in self.columns])
        self.rows[int(row["run"])] = ln
        self._f.write(ln)
        self._f.flush()

    def discard_if_empty(self) -> bool:
        """Close, and remove the table and its side file if no run is in it (a campaign that
        failed before its first run leaves nothing to ``--resume``); True if removed."""
        self._f.close()
        if self.rows:
            return False
        self.path.unlink(missing_ok=True)
        meta_path(self.path).unlink(missing_ok=True)
        return True

    def close(self, sort: bool = True) -> None:
        """Close; with ``sort`` rewrite the table in run order (atomically)."""
        self._f.close()
        if sort:
            body = "".join(self.rows[i] for i in sorted(self.rows))
            _atomic_text(self.path, _line(self.columns) + body)


def read_table(path: str | Path, camp: Campaign) -> list[dict[str, Any]]:
    """Rows of a result table, typed: ints, floats for numeric varies and figures, text else."""
    numeric = {v.column for v in camp.varies if v.kind != "fault"} - {
        v.column
        for v in camp.varies
        if v.dist == "choice" and not all(isinstance(x, int | float) for x in v.values)
    }
    numeric |= {f"{r.name}.value" for r in camp.requirements}
    out = []
    with Path(path).open(encoding="utf-8", newline="") as f:
        for rec in csv.DictReader(f):
            row: dict[str, Any] = {}
            for k, v in rec.items():
                if k in ("run", "seed", "gnss_seed"):
                    row[k] = int(v)
                elif k in numeric:
                    row[k] = float(v)
                else:
                    row[k] = v
            out.append(row)
    return sorted(out, key=lambda r: r["run"])
