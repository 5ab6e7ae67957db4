"""The ci benchmark set end to end through main_search, on two spawned worker processes."""

import csv
import json

import pytest

from swarm.bench.search import METHODS, load_bench_set, main_search

pytestmark = pytest.mark.integration


def test_ci_set_runs_every_method_and_writes_every_output(tmp_path, capsys):
    out = tmp_path / "bench"
    assert main_search(["--quick", "--workers", "2", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "[12/12]" in captured.err  # progress: completed/total
    for name in ("runs.csv", "summary.csv", "summary.json", "table.md", "success_time.png",
                 "final_error.png"):
        path = out / name
        assert path.is_file() and path.stat().st_size > 0, name
    for png in ("success_time.png", "final_error.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    bench = load_bench_set("ci")
    report = json.loads((out / "summary.json").read_text())
    assert report["methods"] == list(METHODS)
    assert [s["method"] for s in report["summary"]] == list(METHODS)
    assert len(report["runs"]) == bench.n_scenarios * len(METHODS)
    assert set(report["by_size"]) == {"4", "8"}
    for s in report["summary"]:
        assert s["runs"] == bench.n_scenarios
        assert 0.0 <= s["success_rate"] <= 1.0
        lo, hi = s["success_ci95"]
        assert 0.0 <= lo <= s["success_rate"] <= hi <= 1.0
        for key in ("time_to_locate_median_s", "time_to_locate_p90_s"):
            assert s[key] is None or 0.0 <= s[key] <= bench.duration_s
        assert 0.0 <= s["false_convergence_rate"] <= 1.0
    for r in report["runs"]:
        assert r["success"] == (r["time_to_locate_s"] is not None)
        assert r["final_error_m"] >= 0.0 and r["path_length_m"] >= 0.0
        assert r["control_effort"] >= 0.0

    with open(out / "runs.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert {r["method"] for r in rows} == set(METHODS)
    table = (out / "table.md").read_text()
    assert all(f"| {m} |" in table for m in METHODS)
    assert all(m in captured.out for m in METHODS)  # the printed table
