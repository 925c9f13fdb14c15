"""Named slots: the layout's generated slot numbers, and no vector indexed by number elsewhere."""

import re
from pathlib import Path

from plant import layout
from plant.params import PARAM, SCHEMA, ix

ROOT = Path(__file__).resolve().parents[2]


def test_slots_are_the_positions_of_the_names():
    for slots, names in (
        (layout.STATE, layout.STATE_NAMES),
        (layout.INPUT, layout.INPUT_NAMES),
        (layout.OUTPUT, layout.OUTPUT_NAMES),
        (layout.LOOP, layout.VECTOR_NAMES),
    ):
        assert [getattr(slots, n) for n in names] == list(range(len(names)))


def test_parameter_slots_are_the_schema_indices():
    for e in SCHEMA:
        section, name = e.key.split(".")
        assert getattr(getattr(PARAM, section), name) == ix(e.key)


def test_no_state_input_or_output_vector_is_indexed_by_number():
    # z, dz, u, aux (one vector) and U (inputs over time), z0 (a start state)
    by_number = re.compile(r"\b(z|dz|z0|u|_u|aux|U)\[(\s*[:\w]+\s*,)?\s*\d+\s*\]")
    found = [
        f"{p.relative_to(ROOT)}:{i}: {line.strip()}"
        for folder in ("plant", "tools", "docs/experiments")
        for p in sorted((ROOT / folder).rglob("*.py"))
        for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
        if by_number.search(line.split("#")[0])
    ]
    assert found == []
