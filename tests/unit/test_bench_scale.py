"""`swarm bench scale`'s figures and comparison (pure parts), and its bad input."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.bench import scale


def _run(errors_n: np.ndarray, times: np.ndarray, offsets=None):
    """positions whose north error from a fixed reference is errors_n (T, N)."""
    t, n = errors_n.shape
    references = np.zeros((t, n, 2))
    offsets = np.zeros((n, 2)) if offsets is None else offsets
    positions = references + offsets[None].copy()
    positions[..., 0] += errors_n
    return dict(times=times, positions=positions, references=references, offsets=offsets,
                source=np.zeros(2))


def test_figures_take_the_farthest_agent_and_the_last_window():
    times = np.arange(0.0, 20.01, 0.1)
    chatter = 0.05 + 0.04 * np.sin(2 * np.pi * times)  # 0.01 .. 0.09 m
    far = np.where(times < 5.0, 10.0 - 2.0 * times, chatter)  # reaches the radius at 5 s
    near = far / 2
    figures = scale.gathering_figures(**_run(np.stack([near, far], axis=1), times),
                                      theta=0.001, radius=0.1, window_s=10.0)
    assert figures["final_m"] == pytest.approx(far[-1])
    tail = times >= 10.0
    assert figures["window_median_m"] == pytest.approx(np.median(far[tail]))
    assert figures["window_max_m"] == pytest.approx(far[tail].max())
    assert figures["window_rms_m"] == pytest.approx(
        np.sqrt(np.mean(np.concatenate([near[tail], far[tail]]) ** 2)))
    assert figures["first_all_within_radius_s"] == pytest.approx(5.0)


def test_only_the_kept_agents_count_as_summary_json_counts_survivors():
    times = np.arange(0.0, 4.01, 0.5)
    errors = np.stack([np.full(times.size, 0.02), np.full(times.size, np.nan)], axis=1)
    every = scale.gathering_figures(**_run(errors, times), theta=0.001, radius=0.1,
                                    window_s=2.0)
    assert np.isnan(every["final_m"])  # a never-heard agent's rows are NaN
    kept = scale.gathering_figures(**_run(errors, times), theta=0.001, radius=0.1,
                                   window_s=2.0, keep=np.array([True, False]))
    assert kept["final_m"] == pytest.approx(0.02) and kept["agents"] == 1


def test_the_report_is_written_as_json_without_nan():
    assert scale._json_safe({"a": [1.0, float("nan")], "b": {"c": float("inf")}}) == {
        "a": [1.0, None], "b": {"c": None}}


def test_the_formation_offsets_are_taken_out_of_the_error():
    times = np.arange(0.0, 4.01, 0.5)
    errors = np.full((times.size, 2), 0.02)
    offsets = np.array([[3.0, 0.0], [0.0, -3.0]])  # each flies its slot about the source
    figures = scale.gathering_figures(**_run(errors, times, offsets), theta=0.001,
                                      radius=0.1, window_s=2.0)
    assert figures["final_m"] == pytest.approx(0.02)
    assert figures["first_all_within_radius_s"] == pytest.approx(0.0)


def test_comparison_ratios_and_checks():
    batch = dict(final_m=0.01, window_median_m=0.05, window_p90_m=0.08, window_max_m=0.09,
                 window_rms_m=0.03, first_all_within_radius_s=6.4)
    procs = dict(final_m=0.03, window_median_m=0.04, window_p90_m=0.06, window_max_m=0.1,
                 window_rms_m=0.027, first_all_within_radius_s=6.4)
    c = scale.compare(batch, procs, overruns=17, dead_at_end=[])
    assert c["ratios"]["final_m"] == pytest.approx(3.0)
    assert c["ratios"]["window_median_m"] == pytest.approx(0.8)
    assert not c["final_within_target"] and c["window_median_within_target"]
    assert c["time_within_target"] and not c["no_overruns"] and c["none_dead"]
    never = dict(procs, first_all_within_radius_s=None)
    c = scale.compare(batch, never, overruns=0, dead_at_end=["agent3"])
    assert c["ratios"]["first_all_within_radius_s"] is None
    assert not c["time_within_target"] and c["no_overruns"] and not c["none_dead"]


@pytest.mark.parametrize("argv, role", [
    (["python3", "-m", "swarm", "agent", "--id", "3"], "agents"),
    (["python3", "-m", "swarm", "vehicle", "--id", "1-64"], "vehicles"),
    (["python3", "-m", "swarm", "router", "--listen", "tcp/x:1"], "router"),
    (["python3", "-m", "swarm", "plume-server"], "plume server"),
    (["python3", "-c", "pass"], "other"),
])
def test_processes_are_told_apart_by_their_command(argv, role):
    assert scale.role_of(argv) == role


@pytest.mark.parametrize("argv, field", [
    (["--agents", "0"], "--agents"),
    (["--agents", "300"], "--agents"),
    (["--duration", "nan"], "--duration"),
    (["--duration", "-1"], "--duration"),
    (["--duration", "5", "--window", "6"], "--window"),
])
def test_bad_options_exit_2_naming_the_option(argv, field, capsys):
    with pytest.raises(SystemExit) as exc:
        scale.main(argv)
    assert exc.value.code == 2
    assert field in capsys.readouterr().err


def test_an_unwritable_out_exits_2_naming_it(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert scale.main(["--agents", "2", "--out", str(blocker / "sub")]) == 2
    assert "--out" in capsys.readouterr().err


def test_an_unknown_scenario_exits_2_before_anything_runs(tmp_path, capsys):
    assert scale.main(["no-such-scenario", "--agents", "2", "--out", str(tmp_path)]) == 2
    assert "no-such-scenario" in capsys.readouterr().err
    assert not (tmp_path / "scale.json").exists()


def test_position_ages_take_the_median_agent_and_the_worst_max():
    stats = [{"position_age_ms_p50": p50, "position_age_ms_p99": p99,
              "position_age_ms_max": mx} for p50, p99, mx in
             ((1.0, 40.0, 90.0), (2.0, 50.0, 260.0), (30.0, 400.0, 550.0))]
    stats.append({"ticks": 10})  # an agent from before the figure: left out
    ages = scale.position_ages(stats)
    assert ages == {"p50_ms": 2.0, "p99_ms": 50.0, "max_ms": 550.0, "agents": 3}
    assert scale.position_ages([{"ticks": 10}]) is None
