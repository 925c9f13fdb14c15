"""``ehpv bench closed-loop``: the figure's shape (the timing itself is a benchmark, not a test)."""

import json

from tools.bench.closed_loop import measure_rtf
from tools.commands.bench_closed_loop import bench_closed_loop_cmd


def test_measure_rtf_reports_positive_factors():
    r = measure_rtf(field_seconds=1.0, repeat=1)
    assert set(r) == {"paper_1400_021_left", "ab_line_20s", "rtf", "rtf_wall"}
    assert all(v > 0 for v in r.values())


def test_cli_json_is_just_rtf(monkeypatch):
    from click.testing import CliRunner

    import tools.commands.bench_closed_loop as b

    monkeypatch.setattr(b, "measure_rtf", lambda daq=False: {"rtf": 21.0, "rtf_wall": 9.0})
    out = CliRunner().invoke(bench_closed_loop_cmd, ["--json"]).output
    assert json.loads(out) == {"rtf": 21.0}
