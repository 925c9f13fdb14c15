"""Campaign files: base scenarios, varied quantities, runs, seed and requirements, in TOML.

Checked completely before any run starts: an unknown key, a wrong type, an impossible range or
a sampled value the scenario schema would refuse raises one :class:`dbc.errors.ConfigError`
naming ``file: section[i].key`` and what was expected. Example::

    [campaign]
    name = "ab_line_tolerances"
    scenarios = ["ab_line_20s.toml"]      # relative to this file, or shipped names
    runs = 400
    seed = 2026

    [[vary]]
    target = "tractor.oil_temp_c"         # a key of the scenario file ([tractor], [gnss], ...)
    dist = "uniform"
    low = -25.0
    high = 60.0

    [[vary]]
    target = "effect.air.fraction"        # a catalogue effect's parameter (plant/effects.py)
    dist = "normal"                       # truncated to [low, high] (default mean +- 4 std)
    mean = 0.01
    std = 0.01
    low = 0.0
    high = 0.05

    [[vary]]
    target = "plant.sensors.wheel_angle_noise"   # any plant parameter, in the file's unit
    dist = "choice"
    values = [0.05, 0.1, 0.2]

    [[vary]]
    target = "fault"                      # a fault kind (scenario [[fault]] fields) or none
    dist = "choice"
    values = [{ kind = "none" }, { kind = "sensor_timeout", message = "LVDT" }]
    weights = [0.5, 0.5]

    [[vary]]
    target = "fault.at_s"                 # its start time
    dist = "uniform"
    low = 5.0
    high = 15.0

    [[requirement]]
    name = "ab_accuracy"
    metric = "xte_rms_m"                  # see tools/campaign/metrics.py
    max = 0.05

Targets: ``scenario.duration_s``, ``tractor.*``, ``gnss.*`` (not ``seed``), ``steering.*``;
``plant.<section>.<name>`` (a plant parameter); ``effect.<name>.<param>`` (with ``channel``
for the sensor effects); ``firmware.<section>.<key>`` (a firmware configuration key);
``fault`` and ``fault.at_s`` / ``fault.duration_s``. The plant and GNSS seeds of every run come
from the campaign seed and the run index through ``numpy.random.SeedSequence(seed,
spawn_key=(run,))``: the run's first child seeds the noise, one further child per varied
quantity draws its value. So run ``i`` is the same whatever else runs, in whatever order.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dbc.errors import ConfigError
from plant.effects import CATALOGUE
from plant.params import BY_KEY
from tools.campaign.metrics import METRICS
from tools.cosim.scenario import (
    FAULT_KINDS,
    SCENARIO_DIR,
    _section,
    check_sections,
    read_toml,
    scenario_from_dict,
)

_CAMPAIGN = {
    "name": ("str", True, None, None),
    "description": ("str", False, "", None),
    "runs": ("int", True, None, (1, 10_000_000)),
    "seed": ("int", True, None, (0, 2**63 - 1)),
}
_VARY = {
    "target": ("str", True, None, None),
    "name": ("str", False, None, None),
    "dist": ("str", True, None, ("uniform", "normal", "choice")),
    "channel": ("str", False, None, None),
}
_DIST = {
    "uniform": {"low": ("float", True, None, None), "high": ("float", True, None, None)},
    "normal": {
        "mean": ("float", True, None, None),
        "std": ("float", True, None, (1e-300, math.inf)),
        "low": ("float", False, None, None),
        "high": ("float", False, None, None),
    },
    "choice": {},
}
_REQUIREMENT = {
    "name": ("str", True, None, None),
    "metric": ("str", True, None, tuple(METRICS)),
    "max": ("float", False, None, None),
    "min": ("float", False, None, None),
    "description": ("str", False, "", None),
}
_SCENARIO_SECTIONS = ("scenario", "tractor", "gnss", "steering")
_TOP = {"campaign", "vary", "requirement"}


@dataclass(frozen=True)
class Vary:
    """One varied quantity: its table column, where it acts, and its distribution."""

    column: str
    target: str
    kind: str  # scenario | plant | firmware | fault | fault_time
    address: tuple[str, ...]
    dist: str
    low: float = math.nan
    high: float = math.nan
    mean: float = math.nan
    std: float = math.nan
    values: tuple[Any, ...] = ()
    weights: tuple[float, ...] | None = None

    def draw(self, rng: np.random.Generator) -> Any:
        """One sample: uniform on [low, high), normal truncated to [low, high], or a choice."""
        if self.dist == "uniform":
            return float(rng.uniform(self.low, self.high))
        if self.dist == "normal":
            while True:  # rejection: the spec check guarantees a usable acceptance rate
                x = float(rng.normal(self.mean, self.std))
                if self.low <= x <= self.high:
                    return x
        i = int(rng.choice(len(self.values), p=self.weights))
        return self.values[i]


@dataclass(frozen=True)
class Requirement:
    """A bound on one metric of every run: ``metric <= limit`` (max) or ``>= limit`` (min)."""

    name: str
    metric: str
    bound: str  # "max" | "min"
    limit: float
    description: str = ""

    def margin(self, value: float) -> float:
        """How far ``value`` is on the failing side of the limit (> 0 fails)."""
        return value - self.limit if self.bound == "max" else self.limit - value


@dataclass(frozen=True)
class Campaign:
    """A validated campaign: base scenario documents (absolute paths), varies, requirements."""

    name: str
    description: str
    source: str
    seed: int
    runs: int
    bases: tuple[tuple[str, dict], ...]  # (name, scenario TOML document)
    varies: tuple[Vary, ...]
    requirements: tuple[Requirement, ...]
    fingerprint: str

    @property
    def columns(self) -> list[str]:
        """The result table's columns, in order."""
        cols = ["run", "scenario", "seed", "gnss_seed"]
        cols += [v.column for v in self.varies]
        for r in self.requirements:
            cols += [f"{r.name}.value", f"{r.name}.verdict"]
        return [*cols, "trace_sha256"]

    @property
    def metrics(self) -> tuple[str, ...]:
        """The metrics the requirements need, each once."""
        return tuple(dict.fromkeys(r.metric for r in self.requirements))


def fault_label(value: dict) -> str:
    """Table text of a fault choice: ``none`` or ``kind(field=value, ...)``."""
    args = ", ".join(f"{k}={v}" for k, v in value.items() if k != "kind")
    return value["kind"] if not args else f"{value['kind']}({args})"


def run_seeds(camp: Campaign, run: int) -> tuple[int, int, np.random.SeedSequence]:
    """Plant and GNSS seeds of run ``run`` and the sequence its sampled values come from."""
    ss = np.random.SeedSequence(camp.seed, spawn_key=(run,))
    noise, values = ss.spawn(2)
    plant_seed, gnss_seed = (int(s) for s in noise.generate_state(2, dtype=np.uint32))
    return plant_seed, gnss_seed, values


def sample(camp: Campaign, run: int) -> tuple[dict, dict[str, Any]]:
    """The scenario document of run ``run`` and its row's sampled columns."""
    plant_seed, gnss_seed, vs = run_seeds(camp, run)
    children = vs.spawn(len(camp.varies) + 1)
    pick = np.random.default_rng(children[0])
    bi = int(pick.integers(len(camp.bases))) if len(camp.bases) > 1 else 0
    name, base = camp.bases[bi]
    row: dict[str, Any] = {"run": run, "scenario": name, "seed": plant_seed, "gnss_seed": gnss_seed}
    drawn = {
        v.column: v.draw(np.random.default_rng(c))
        for v, c in zip(camp.varies, children[1:], strict=True)
    }
    doc = apply_values(camp, base, drawn)
    doc["scenario"]["seed"] = plant_seed
    doc.setdefault("gnss", {})["seed"] = gnss_seed
    for v in camp.varies:
        x = drawn[v.column]
        row[v.column] = fault_label(x) if v.kind == "fault" else x
    return doc, row


def apply_values(camp: Campaign, base: dict, drawn: dict[str, Any]) -> dict:
    """``base`` with each vary's value written where it acts (a new document)."""
    doc = copy.deepcopy(base)
    fault: dict | None = None
    timing: dict[str, float] = {}
    for v in camp.varies:
        x = drawn[v.column]
        if v.kind == "scenario":
            doc.setdefault(v.address[0], {})[v.address[1]] = x
        elif v.kind == "plant":
            pl = doc.setdefault("plant", {})
            pl.setdefault("overrides", {})[v.address[0]] = x
        elif v.kind == "firmware":
            t = doc.setdefault("firmware", {}).setdefault("overrides", {})
            for k in v.address[:-1]:
                t = t.setdefault(k, {})
            t[v.address[-1]] = x
        elif v.kind == "fault":
            fault = dict(x)
        else:
            timing[v.address[0]] = x
    if fault is not None and fault["kind"] != "none":
        doc.setdefault("fault", []).append({**timing, **fault})
    return doc


def _target(src: str, where: str, raw: dict) -> tuple[str, tuple[str, ...], float, float]:
    """Where a target acts and the range the plant or effect schema allows (nan if checked
    only through the scenario schema)."""
    target = raw["target"]
    head, _, rest = target.partition(".")
    if raw.get("channel") is not None and head != "effect":
        raise ConfigError(f"{src}: {where}.channel is only for effect targets")
    if target == "fault":
        return "fault", (), math.nan, math.nan
    if head == "fault" and rest in ("at_s", "duration_s"):
        return "fault_time", (rest,), math.nan, math.nan
    if head in _SCENARIO_SECTIONS and rest and "." not in rest:
        if rest == "seed":
            raise ConfigError(
                f"{src}: {where}.target = {target!r}: seeds come from the campaign seed"
            )
        return "scenario", (head, rest), math.nan, math.nan
    if head == "plant":
        if rest not in BY_KEY:
            raise ConfigError(
                f"{src}: {where}.target = {target!r}: unknown plant parameter {rest!r}; "
                "expected plant.<section>.<name> of plant/params.py"
            )
        e = BY_KEY[rest]
        return "plant", (rest,), e.lo, e.hi
    if head == "effect":
        name, _, pname = rest.partition(".")
        if name not in CATALOGUE:
            raise ConfigError(
                f"{src}: {where}.target = {target!r}: unknown effect {name!r}; expected one of "
                + ", ".join(sorted(CATALOGUE))
            )
        eff = CATALOGUE[name]
        try:
            p = eff.param(pname)
        except KeyError:
            raise ConfigError(
                f"{src}: {where}.target = {target!r}: effect {name!r} has no parameter "
                f"{pname!r}; expected one of {', '.join(q.name for q in eff.params)}"
            ) from None
        ch = raw.get("channel")
        if eff.channels and ch not in eff.channels:
            raise ConfigError(
                f"{src}: {where}.channel = {ch!r}: effect {name!r} needs one of "
                + ", ".join(eff.channels)
            )
        if not eff.channels and ch is not None:
            raise ConfigError(f"{src}: {where}.channel: effect {name!r} has no channel")
        return "plant", (p.key.format(channel=ch),), p.min, p.max
    if head == "firmware" and rest:
        return "firmware", tuple(rest.split(".")), math.nan, math.nan
    raise ConfigError(
        f"{src}: {where}.target = {target!r}: expected scenario.duration_s, tractor.*, "
        "gnss.*, steering.*, plant.<param>, effect.<name>.<param>, firmware.<section>.<key>, "
        "fault, fault.at_s or fault.duration_s"
    )


def _vary(src: str, i: int, raw: Any) -> Vary:
    where = f"vary[{i}]"
    if not isinstance(raw, dict):
        raise ConfigError(f"{src}: {where} must be a table")
    dist = raw.get("dist")
    head_keys = set(_VARY)
    head = _section(src, where, {k: v for k, v in raw.items() if k in head_keys}, _VARY)
    rest = {k: v for k, v in raw.items() if k not in head_keys}
    list_keys = {"values", "weights"} if dist == "choice" else set()
    args = _section(
        src,
        where,
        {k: v for k, v in rest.items() if k not in list_keys},
        _DIST[head["dist"]],
        extra_ok=head_keys | list_keys,
    )
    kind, address, lo, hi = _target(src, where, head)
    column = head["name"] or head["target"]
    if column in ("run", "scenario", "seed", "gnss_seed", "trace_sha256"):
        raise ConfigError(f"{src}: {where}.name = {column!r} is a reserved column name")
    if head["dist"] == "choice":
        values = raw.get("values")
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{src}: {where}.values: expected a non-empty list")
        if kind == "fault":
            for j, x in enumerate(values):
                if not isinstance(x, dict) or x.get("kind") not in ("none", *FAULT_KINDS):
                    raise ConfigError(
                        f"{src}: {where}.values[{j}] = {x!r}: expected a table with kind = "
                        f"'none' or one of {', '.join(FAULT_KINDS)}"
                    )
        elif any(isinstance(x, dict | list) for x in values):
            raise ConfigError(f"{src}: {where}.values: expected numbers or strings")
        if kind in ("plant", "fault_time") and not all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in values
        ):
            raise ConfigError(f"{src}: {where}.values: expected numbers for {head['target']}")
        values = [float(x) if kind in ("plant", "fault_time") else x for x in values]
        weights = raw.get("weights")
        if weights is not None:
            if (
                not isinstance(weights, list)
                or len(weights) != len(values)
                or not all(
                    isinstance(w, int | float) and not isinstance(w, bool) and w >= 0
                    for w in weights
                )
                or sum(weights) <= 0
            ):
                raise ConfigError(
                    f"{src}: {where}.weights: expected {len(values)} non-negative numbers "
                    "with a positive sum"
                )
            weights = tuple(float(w) / sum(weights) for w in weights)
        return Vary(column, head["target"], kind, address, "choice", values=tuple(values),
                    weights=weights)  # fmt: skip
    if kind == "fault":
        raise ConfigError(f"{src}: {where}: target 'fault' takes dist = 'choice'")
    if head["dist"] == "uniform":
        low, high = args["low"], args["high"]
        mean = std = math.nan
    else:
        mean, std = args["mean"], args["std"]
        low = args["low"] if args["low"] is not None else mean - 4.0 * std
        high = args["high"] if args["high"] is not None else mean + 4.0 * std
        mass = 0.5 * (
            math.erf((high - mean) / (std * math.sqrt(2))) - math.erf((low - mean) / (std * 2**0.5))
        )
        if mass < 1e-3:
            raise ConfigError(
                f"{src}: {where}: [low, high] = [{low:g}, {high:g}] holds {mass:.1e} of the "
                f"normal({mean:g}, {std:g}): expected an interval around the mean"
            )
    if not low < high:
        raise ConfigError(f"{src}: {where}: low = {low:g} must be less than high = {high:g}")
    if math.isfinite(lo) and not (lo <= low and high <= hi):
        raise ConfigError(
            f"{src}: {where}: [{low:g}, {high:g}] leaves the range of {head['target']}: "
            f"expected within {lo:g} to {hi:g}"
        )
    return Vary(column, head["target"], kind, address, head["dist"], low, high, mean, std)


def _requirement(src: str, i: int, raw: Any) -> Requirement:
    where = f"requirement[{i}]"
    r = _section(src, where, raw, _REQUIREMENT)
    if (r["max"] is None) == (r["min"] is None):
        raise ConfigError(f"{src}: {where}: expected exactly one of max or min")
    bound = "max" if r["max"] is not None else "min"
    return Requirement(r["name"], r["metric"], bound, r[bound], r["description"])


def _base(src: str, here: Path, i: int, name: Any) -> tuple[str, dict]:
    """One base scenario's document with its plant/firmware file paths made absolute."""
    where = f"campaign.scenarios[{i}]"
    if not isinstance(name, str):
        raise ConfigError(f"{src}: {where} = {name!r}: expected a scenario file name")
    p = here / name
    if not p.is_file() and not Path(name).suffix and (SCENARIO_DIR / f"{name}.toml").is_file():
        p = SCENARIO_DIR / f"{name}.toml"
    if not p.is_file():
        raise ConfigError(f"{src}: {where} = {name!r}: scenario file not found (looked at {p})")
    try:
        doc = read_toml(p)
    except ConfigError as exc:
        raise ConfigError(f"{src}: {where}: {exc}") from None
    for sec, key in (("plant", "params"), ("firmware", "config")):
        v = doc.get(sec, {}).get(key) if isinstance(doc.get(sec), dict) else None
        if isinstance(v, str) and not Path(v).is_absolute():
            doc[sec][key] = str((p.parent / v).resolve())
    scenario_from_dict(doc, source=str(p))  # the base itself must be valid
    return str(doc["scenario"]["name"]), doc


def _corners(camp: Campaign) -> list[tuple[str, dict[str, Any]]]:
    """Sample sets that reach every extreme: all low, each vary's every extreme with the
    others low, all high (the label of a set names what it tries)."""

    def extreme(v: Vary, hi: bool) -> Any:
        if v.dist == "choice":
            return v.values[-1 if hi else 0]
        return v.high if hi else v.low

    low = {v.column: extreme(v, False) for v in camp.varies}
    sets = [("all varies at their low", low)]
    for k, v in enumerate(camp.varies):
        xs = v.values if v.dist == "choice" else (v.low, v.high)
        for j, x in enumerate(xs):
            what = f"values[{j}]" if v.dist == "choice" else ("low", "high")[j]
            sets.append((f"vary[{k}] {v.target} at its {what}, others low", {**low, v.column: x}))
    sets.append(("all varies at their high", {v.column: extreme(v, True) for v in camp.varies}))
    return sets


def _check_corners(camp: Campaign) -> None:
    has_fault = any(v.kind == "fault" for v in camp.varies)
    if any(v.kind == "fault_time" for v in camp.varies) and not has_fault:
        raise ConfigError(f"{camp.source}: fault.at_s / fault.duration_s need a 'fault' vary")
    timed = any(v.kind == "fault_time" and v.address == ("at_s",) for v in camp.varies)
    for v in camp.varies:
        if v.kind == "fault" and not timed:
            for j, x in enumerate(v.values):
                if x["kind"] != "none" and "at_s" not in x:
                    raise ConfigError(
                        f"{camp.source}: vary '{v.column}' values[{j}]: expected at_s in the "
                        "table or a vary with target = 'fault.at_s'"
                    )
    for bname, base in camp.bases:
        for label, drawn in _corners(camp):
            doc = apply_values(camp, base, drawn)
            try:
                scenario_from_dict(doc, source=f"scenario {bname!r}")
            except ConfigError as exc:
                raise ConfigError(f"{camp.source}: sampled values ({label}): {exc}") from None


def campaign_from_dict(data: Any, source: str, here: Path, runs: int | None = None) -> Campaign:
    """Validate a parsed campaign table (``here``: the directory relative names start from)."""
    src = source
    check_sections(src, data, "campaign", _TOP, ("campaign",))
    raw_c = data["campaign"]
    if not isinstance(raw_c, dict):
        raise ConfigError(f"{src}: [campaign] must be a table")
    c = _section(src, "campaign", {k: v for k, v in raw_c.items() if k != "scenarios"}, _CAMPAIGN,
                 extra_ok={"scenarios"})  # fmt: skip
    names = raw_c.get("scenarios")
    if not isinstance(names, list) or not names:
        raise ConfigError(f"{src}: campaign.scenarios: expected a non-empty list of scenarios")
    bases = tuple(_base(src, here, i, n) for i, n in enumerate(names))
    raw_v = data.get("vary", [])
    raw_r = data.get("requirement", [])
    if not isinstance(raw_v, list) or not isinstance(raw_r, list):
        raise ConfigError(f"{src}: varies and requirements are [[vary]] / [[requirement]] tables")
    if not raw_r:
        raise ConfigError(f"{src}: expected at least one [[requirement]]")
    varies = tuple(_vary(src, i, v) for i, v in enumerate(raw_v))
    reqs = tuple(_requirement(src, i, r) for i, r in enumerate(raw_r))
    for label, items in (
        ("vary", [v.column for v in varies]),
        ("requirement", [r.name for r in reqs]),
    ):
        dup = {x for x in items if items.count(x) > 1}
        if dup:
            raise ConfigError(f"{src}: {label} name {sorted(dup)[0]!r} appears twice")
    targets = [v.target for v in varies if v.kind != "plant"] + [
        v.address[0] for v in varies if v.kind == "plant"
    ]
    dup = {x for x in targets if targets.count(x) > 1}
    if dup:
        raise ConfigError(f"{src}: two varies set {sorted(dup)[0]!r}")
    if runs is not None and runs < 1:
        raise ConfigError(f"--runs {runs}: expected 1 or more")
    # Everything that decides a run's row except the run count: a table may be resumed or
    # extended only by the campaign that started it.
    key = {k: v for k, v in data.items() if k != "campaign"}
    key["campaign"] = {k: v for k, v in raw_c.items() if k not in ("runs", "description")}
    key["bases"] = [b for _, b in bases]
    fp = hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()
    camp = Campaign(
        name=c["name"],
        description=c["description"],
        source=src,
        seed=c["seed"],
        runs=runs if runs is not None else c["runs"],
        bases=bases,
        varies=varies,
        requirements=reqs,
        fingerprint=fp,
    )
    _check_corners(camp)
    return camp


def load_campaign(path: str | Path, runs: int | None = None) -> Campaign:
    """Read and validate a campaign TOML file (``runs`` overrides ``campaign.runs``)."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"campaign file {str(path)!r} not found")
    return campaign_from_dict(read_toml(p), str(p), p.parent, runs)
