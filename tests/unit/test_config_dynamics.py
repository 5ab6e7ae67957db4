import math

import numpy as np
import pytest
from scipy.integrate import quad

from swarm.app.scenarios import builtin_names, load_scenario
from swarm.core import dynamics
from swarm.core.config import DynamicsConfig, chirp_samples_per_period
from swarm.core.errors import ConfigError


def test_builtins_load():
    names = builtin_names()
    for required in ("paper-consensus", "paper-formation", "plume-consensus", "plume-formation"):
        assert required in names
        assert load_scenario(required).n_agents == 4


@pytest.mark.parametrize(
    "body, field, value",
    [
        ("[gains]\nlambda1 = -2.0\n", "gains.lambda1", "-2.0"),
        ("[gains]\nlamda1 = 2.0\n", "gains.lamda1", "2.0"),
        ("duration_s = \"long\"\n", "duration_s", "'long'"),
        ("[wind]\nspeed = nan\n", "wind.speed", "nan"),
    ],
)
def test_bad_scenario_file_names_the_field_and_value(tmp_path, body, field, value):
    base = (
        'initial_positions = [[0.0, 0.0], [1.0, 1.0]]\n'
        + body
        + '[graph]\nadjacency = [[0, 0], [1, 0]]\npinning = [1, 0]\n'
    )
    path = tmp_path / "bad.toml"
    path.write_text(base)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert str(path) in msg and field in msg and value in msg


def test_shape_mismatch_is_named(tmp_path):
    path = tmp_path / "shape.toml"
    path.write_text('initial_positions = [[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]\n'
                    '[graph]\nadjacency = [[0, 0], [1, 0]]\npinning = [1, 0]\n')
    with pytest.raises(ConfigError, match="graph.adjacency: must be 3x3"):
        load_scenario(path)


def test_unknown_scenario_lists_builtins():
    with pytest.raises(ConfigError, match="paper-consensus"):
        load_scenario("no-such-scenario")


def test_chirp_increment_is_exact():
    p = DynamicsConfig(drift="zero")
    for t0, dt in [(0.0, 0.5), (10.0, 0.01), (29.9, 0.1)]:
        exact = quad(lambda t: 0.3 * math.sin(math.pi**2 * t * t), t0, t0 + dt, limit=500)[0]
        assert dynamics.time_terms_increment(p, t0, dt) == pytest.approx(exact, abs=1e-12)


def test_time_terms_do_not_depend_on_the_step():
    p = DynamicsConfig(drift_gain=0.0)
    results = []
    for dt in (0.001, 0.02):
        x, v = np.zeros((1, 2)), np.zeros((1, 2))
        for k in range(int(round(3.0 / dt))):
            x, v = dynamics.step(p, x, v, np.zeros((1, 2)), k * dt, dt)
        results.append(x)
    np.testing.assert_allclose(results[0], results[1], atol=1e-9)


def test_chirp_resolution_check():
    # at t = 30 s the chirp turns at 2 pi^2 30 = 592 rad/s: 2 kHz gives ~21 samples/period
    assert 20 < chirp_samples_per_period(2000.0, 30.0) < 22


def test_vehicle_lag_and_limits():
    p = DynamicsConfig(velocity_lag_s=0.5, vehicle_max_speed=2.0, vehicle_max_accel=1.0)
    v = dynamics.actuate(p, np.zeros((1, 2)), np.array([[10.0, 0.0]]), 0.1)
    assert np.linalg.norm(v) == pytest.approx(0.1)  # accel bound 1 m/s^2 for 0.1 s
