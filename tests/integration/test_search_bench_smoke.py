"""The ci benchmark set end to end through main_search, on two spawned worker processes.

The ci set is tiny (2 scenarios x 10 methods, 40 s each: a pipeline check, not a
result), but it is seeded, so its numbers are fixed: the tests below check that a
second run reproduces them row for row, and the ordering the full benchmark shows
(docs/benchmarks.md: paper-consensus+ beats random-walk, whose success is 0).
"""

import csv
import io
import json
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import pytest

from swarm.bench.search import METHODS, RUN_COLUMNS, load_bench_set, main_search

pytestmark = pytest.mark.system  # worker processes (spawned), and `swarm bench` as one

# Wall-clock seconds of each run: the one column that may differ between two runs.
TIMING_COLUMNS = {"wall_s"}


def bench_search(out: Path, *args: str) -> tuple[int, str, str]:
    """main_search(--quick ... --out out) -> (exit code, stdout, stderr)."""
    stdout, stderr = io.StringIO(), io.StringIO()
    with redirect_stdout(stdout), redirect_stderr(stderr):
        code = main_search(["--quick", *args, "--out", str(out)])
    return code, stdout.getvalue(), stderr.getvalue()


def runs_csv(out: Path) -> list[dict]:
    with open(out / "runs.csv") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def pooled(tmp_path_factory):
    """The ci set on two spawned worker processes, with plots: (out dir, stdout, stderr)."""
    out = tmp_path_factory.mktemp("bench") / "pooled"
    code, stdout, stderr = bench_search(out, "--workers", "2")
    assert code == 0, stderr
    return out, stdout, stderr


def test_ci_set_runs_every_method_and_writes_every_output(pooled):
    out, stdout, stderr = pooled
    assert "2 scenarios x 10 methods = 20 runs" in stderr
    assert not (out / "runs.partial.csv").exists()  # removed once runs.csv is written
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
        lo, hi = s["success_ci95"]
        assert 0.0 <= lo <= s["success_rate"] <= hi <= 1.0
        for key in ("time_to_locate_median_s", "time_to_locate_p90_s"):
            assert s[key] is None or 0.0 <= s[key] <= bench.duration_s
    for r in report["runs"]:
        assert r["success"] == (r["time_to_locate_s"] is not None)

    rows = runs_csv(out)
    assert list(rows[0]) == list(RUN_COLUMNS)
    # Sorted by (scenario, method order), whatever order the pool finished them in.
    assert [(r["scenario"], r["method"]) for r in rows] == [
        (str(i), m) for i in range(bench.n_scenarios) for m in METHODS
    ]
    table = (out / "table.md").read_text().splitlines()
    first_cells = [line.split("|")[1].strip() for line in table[2:]]  # after header, rule
    assert first_cells == list(METHODS)
    assert all(m in stdout for m in METHODS)  # the printed table


def test_a_second_run_in_one_process_gives_the_same_rows(pooled, tmp_path):
    # Same set, but one worker (no pool) and no plots: the results may depend on neither.
    code, _, stderr = bench_search(tmp_path / "serial", "--workers", "1", "--no-plots")
    assert code == 0, stderr

    def results(out: Path) -> list[dict]:
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in runs_csv(out)]

    first, second = results(pooled[0]), results(tmp_path / "serial")
    assert len(first) == 20
    assert second == first


def test_paper_consensus_plus_beats_random_walk_on_the_ci_set(pooled):
    report = json.loads((pooled[0] / "summary.json").read_text())
    summary = {s["method"]: s for s in report["summary"]}
    plus, walk = summary["paper-consensus+"], summary["random-walk"]
    assert walk["successes"] == 0
    assert plus["successes"] >= 1
    assert plus["final_error_median_m"] < 0.5 * walk["final_error_median_m"]
    # ... and in every scenario, not only on the median.
    final = {(r["scenario"], r["method"]): r["final_error_m"] for r in report["runs"]}
    for i in range(report["set"]["n_scenarios"]):
        assert final[(i, "paper-consensus+")] < final[(i, "random-walk")], i


def test_an_interrupted_benchmark_keeps_the_runs_it_finished(tmp_path):
    """Ctrl-C part-way: exit 130, and every finished run is in runs.partial.csv."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "interrupted"
    # 40 runs of about 1 s each: --quick (18 short runs) once ended in 5.5 s, before the
    # test's signal arrived.
    # SIGINT back to its default in the child, as at a terminal: a shell that starts a
    # job in the background (`cmd &`, as a CI runner may) has it ignored, the child
    # inherits that, and Python then installs no KeyboardInterrupt handler.
    with subprocess.Popen([sys.executable, "-m", "swarm", "bench", "search", "--set",
                           "default", "--scenarios", "20", "--methods",
                           "paper-consensus,paper-consensus+", "--workers", "1",
                           "--no-plots", "--out", str(out)],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL)
                          ) as proc:
        partial = out / "runs.partial.csv"
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline:
            if partial.exists() and len(partial.read_text().splitlines()) >= 3:  # header + 2
                break
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        try:
            _, stderr = proc.communicate(timeout=60.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, stderr = proc.communicate()
            raise AssertionError(f"still running 60 s after SIGINT: {stderr[-2000:]}") from None
    assert proc.returncode == 130, stderr[-2000:]
    with open(partial) as fh:
        kept = list(csv.DictReader(fh))
    assert len(kept) >= 2 and set(kept[0]) == set(RUN_COLUMNS)
    assert all(r["method"] in METHODS for r in kept)
    assert f"{len(kept)} of 40 runs kept in {partial}" in stderr
    assert not (out / "runs.csv").exists()
