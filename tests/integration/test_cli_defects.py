"""The `swarm` command as a user meets it: bad input is refused up front, output tells the truth.

Real processes (`python -m swarm ...`), each a few seconds at most.
"""

import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.system


def swarm(*args: str, cwd=None, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "swarm", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=cwd)


def _one_error_line(run: subprocess.CompletedProcess, prefix: str) -> str:
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1, run.stderr
    assert lines[0].startswith(prefix), lines[0]
    return lines[0]


def test_unwritable_out_and_negative_seed_are_refused_before_simulating():
    run = swarm("simulate", "paper-consensus", "--out", "/proc/x/run")
    assert run.returncode == 2 and "simulating" not in run.stdout
    line = _one_error_line(run, "swarm simulate: error: --out /proc/x/run")
    assert "Traceback" not in run.stderr and "cannot write" in line
    run = swarm("simulate", "paper-consensus", "--seed", "-3")
    assert run.returncode == 2 and "simulating" not in run.stdout
    assert "seed" in _one_error_line(run, "swarm simulate: error: ")


def test_no_figures_says_so_and_both_locate_times_are_printed(tmp_path):
    out = tmp_path / "run"
    run = swarm("simulate", "plume-consensus", "--duration", "6", "--no-figures", "--out",
                str(out))
    assert run.returncode == 0, run.stderr
    assert "npz/.csv)" in run.stdout and ", figures)" not in run.stdout
    assert not list(out.glob("*.png"))
    assert "first_time_all_within_radius_s" in run.stdout and "time_to_locate_s" in run.stdout
    run = swarm("simulate", "paper-consensus", "--duration", "3", "--out", str(tmp_path / "f"))
    assert ", figures)" in run.stdout and list((tmp_path / "f").glob("*.png"))


def test_a_graph_without_a_spanning_tree_is_refused_by_every_entry(cut_graph, tmp_path):
    for args, prefix in (
        (["agent", "--id", "1", "--scenario", str(cut_graph)], "swarm agent: error: "),
        (["vehicle", "--id", "1", "--scenario", str(cut_graph)], "swarm vehicle: error: "),
        (["plume-server", "--scenario", str(cut_graph)], "swarm plume-server: error: "),
        (["simulate", str(cut_graph), "--out", str(tmp_path / "sim")], "swarm simulate: error: "),
        (["launch", str(cut_graph), "--out", str(tmp_path / "launch")], "swarm launch: error: "),
    ):
        run = swarm(*args, timeout=60.0)
        assert run.returncode == 2, (args, run.stderr)
        line = _one_error_line(run, prefix)
        assert "agent(s) 3, 4" in line and "graph.pinning" in line, line
    assert not (tmp_path / "launch").exists()  # nothing started, nothing written


def test_a_reader_that_goes_away_ends_the_command_quietly_as_sigpipe_would():
    # `swarm scenarios | head -0`: the pipe's reader is gone before the first line is
    # written, so every write fails with EPIPE (Python ignores SIGPIPE and raises).
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        # Block-buffered, as stdout into a pipe is unless PYTHONUNBUFFERED is set: then the
        # write that fails is the last flush, not a print.
        env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
        run = subprocess.run([sys.executable, "-m", "swarm", "scenarios"], stdout=write_end,
                             stderr=subprocess.PIPE, text=True, timeout=60.0, env=env)
    finally:
        os.close(write_end)
    assert "Traceback" not in run.stderr and "BrokenPipeError" not in run.stderr, run.stderr
    assert run.returncode == 141, (run.returncode, run.stderr)


def test_version_is_the_installed_distributions():
    import swarm as package

    run = swarm("--version", timeout=60.0)
    assert run.returncode == 0
    assert run.stdout.strip() == f"swarm {package.__version__}"
    assert package.__version__ != "0+unknown"
