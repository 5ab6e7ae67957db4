import numpy as np
import pytest

from swarm.core import controller
from swarm.core.config import GainsConfig
from swarm.core.graph import paper_graph, spanning_tree_graph

TABLE1 = GainsConfig(inverse="centralised", max_speed=None, gamma_floor=0.0)


def test_s_times_sdot_negative_off_manifold():
    """Closed loop with exact f and no disturbance: s * s_dot < 0 for every agent and axis."""
    g = paper_graph()
    rng = np.random.default_rng(3)
    ref = np.zeros((4, 2))
    for _ in range(20):
        x = rng.uniform(-0.5, 0.5, size=(4, 2))
        f = 0.1 * np.sin(x)  # the true drift, compensated exactly
        out = controller.swarm_control(g, TABLE1, x, ref, np.zeros((4, 2)), f)
        h = 1e-6
        x2 = x + h * (f + out.u)
        s2 = controller.sliding_surface(g.h_matrix @ (x2 - ref), TABLE1)
        sdot = (s2 - out.s) / h
        mask = np.abs(out.s) > 1e-6
        assert np.all(out.s[mask] * sdot[mask] < 0)
        # and s_dot matches the reaching law
        np.testing.assert_allclose(sdot[mask], controller.reaching_law(out.s, TABLE1)[mask],
                                   rtol=5e-3)  # forward difference, h = 1e-6


def test_gamma_underflows_without_floor_and_is_floored_with_it():
    eps = np.array([[10.0, -10.0]])
    assert np.all(controller.gamma(eps, TABLE1) == 0.0)
    floored = GainsConfig(gamma_floor=1e-3)
    assert np.all(controller.gamma(eps, floored) == 1e-3)


def test_saturation_keeps_direction():
    g = paper_graph()
    x = np.array([[-40.0, 35.0], [45.0, 50.0], [30.0, -45.0], [-50.0, -30.0]])
    zero = np.zeros((4, 2))
    free = controller.swarm_control(g, GainsConfig(inverse="centralised", max_speed=None), x,
                                    zero, zero, zero)
    bounded = controller.swarm_control(g, GainsConfig(inverse="centralised", max_speed=3.0), x,
                                       zero, zero, zero)
    norms = np.linalg.norm(free.u, axis=1)
    # Gamma floored at 1e-3: a huge raw command. (Agent 3's is 0 here: with every
    # tanh saturated, H^-1 cancels its term against agent 2's; it waits for 2.)
    moving = norms > 1e3
    assert moving.sum() == 3
    np.testing.assert_allclose(np.linalg.norm(bounded.u[moving], axis=1), 3.0)
    unit = free.u[moving] / norms[moving, None]
    np.testing.assert_allclose(bounded.u[moving] / 3.0, unit, atol=1e-12)
    assert bounded.saturated[moving].all()


def test_distributed_jacobi_matches_centralised_after_depth_ticks():
    g = spanning_tree_graph(12, np.random.default_rng(1))
    rng = np.random.default_rng(2)
    x = rng.normal(size=(12, 2))
    zero = np.zeros((12, 2))
    cen = controller.swarm_control(g, GainsConfig(inverse="centralised", max_speed=None), x,
                                   zero, zero, zero)
    dist_gains = GainsConfig(inverse="distributed", max_speed=None)
    v = None
    for _ in range(12):  # depth of a 12-node tree is at most 11
        out = controller.swarm_control(g, dist_gains, x, zero, zero, zero, previous_jacobi=v)
        v = out.jacobi_term
    np.testing.assert_allclose(out.u, cen.u, rtol=1e-9, atol=1e-12)
    local = controller.swarm_control(g, GainsConfig(inverse="local", max_speed=None), x, zero,
                                     zero, zero)
    assert not np.allclose(local.u, cen.u)


def test_agent_control_equals_the_batch_row():
    g = paper_graph()
    gains = GainsConfig(inverse="distributed")
    rng = np.random.default_rng(5)
    x = rng.normal(size=(4, 2))
    ref = rng.normal(size=(4, 2))
    off = rng.normal(size=(4, 2))
    f = rng.normal(size=(4, 2))
    prev = rng.normal(size=(4, 2))
    batch = controller.swarm_control(g, gains, x, ref, off, f, previous_jacobi=prev)
    e = x - ref - off
    for i in range(4):
        nbrs = g.in_neighbours(i)
        one = controller.agent_control(
            gains, g.h_diagonal[i], e[i], g.adjacency[i, nbrs], e[nbrs], prev[nbrs], f[i]
        )
        np.testing.assert_allclose(one.u[0], batch.u[i])
        np.testing.assert_allclose(one.eps[0], batch.eps[i])


@pytest.mark.parametrize("inverse", ["local", "distributed"])
@pytest.mark.parametrize("floor", [0.0, 0.05])
@pytest.mark.parametrize("max_speed", [None, 2.0])
@pytest.mark.parametrize("scale", [0.01, 1.0, 30.0])
@pytest.mark.parametrize("saturation", ["command", "switching", "guarded"])
def test_the_scalar_agent_kernel_equals_the_batch_rows(inverse, floor, max_speed, scale,
                                                       saturation):
    """agent_control (Python floats) against swarm_control (numpy), every output, from
    errors near zero to the paper-exact overflow (Gamma underflows with floor 0)."""
    g = paper_graph()
    # A guard radius inside the errors drawn, so that the guard's branch is compared too.
    gains = GainsConfig(inverse=inverse, gamma_floor=floor, max_speed=max_speed,
                        saturation=saturation, guard_radius_m=0.5 * scale)
    r_max = controller.switching_limit(g, gains)
    rng = np.random.default_rng(int(scale * 100) + int(floor * 100))
    x = scale * rng.normal(size=(4, 2))
    x[0, 1] = 0.0  # an axis exactly on target: sign(s) = 0
    ref, off = np.zeros((4, 2)), np.zeros((4, 2))
    f, prev = rng.normal(size=(4, 2)), rng.normal(size=(4, 2))
    with np.errstate(all="ignore"):
        batch = controller.swarm_control(g, gains, x, ref, off, f, previous_jacobi=prev)
    for i in range(4):
        nbrs = g.in_neighbours(i)
        one = controller.agent_control(gains, g.h_diagonal[i], x[i], g.adjacency[i, nbrs],
                                       x[nbrs], prev[nbrs], f[i], switching_max=r_max)
        # 1 - tanh^2 near tanh = 1 cancels: numpy's and libm's tanh differ by an ulp
        # there, which moves a Gamma of 1e-10 by a few parts in 1e6.
        rtol = 1e-4 if (batch.gamma[i] < 1e-6).any() else 1e-12
        for name in ("u", "eps", "s", "gamma", "jacobi_term"):
            np.testing.assert_allclose(getattr(one, name)[0], getattr(batch, name)[i],
                                       rtol=rtol, atol=1e-12, err_msg=name)
        assert one.saturated[0] == batch.saturated[i]
        assert np.isfinite(one.u).all()


@pytest.mark.parametrize("inverse", ["local", "distributed"])
def test_distributed_forms_also_drive_eps_down(inverse):
    g = paper_graph()
    gains = GainsConfig(inverse=inverse, max_speed=5.0)
    x = np.array([[1.0, -0.5], [0.3, 0.8], [-0.7, 0.2], [0.5, 0.5]])
    v = None
    for _ in range(2000):
        out = controller.swarm_control(g, gains, x, np.zeros((4, 2)), np.zeros((4, 2)),
                                       np.zeros((4, 2)), previous_jacobi=v)
        v = out.jacobi_term
        x = x + 0.002 * out.u
    assert np.abs(x).max() < 1e-3


#: The graph of the benchmark's default-039 (8 agents; 2, 3, 4, 5 form a directed cycle).
CYCLE_A = np.array([[0, 0, 0, 0, 0, 0, 0, 0], [1, 0, 0, 0, 1, 0, 0, 0], [0, 1, 0, 0, 0, 0, 0, 0],
                    [0, 1, 1, 0, 0, 0, 0, 0], [0, 0, 0, 1, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0, 0, 0],
                    [0, 0, 0, 0, 1, 0, 0, 0], [1, 0, 0, 0, 0, 0, 0, 0]], float)


def test_a_bounded_switching_term_keeps_the_decoupling_where_scaled_commands_run_away():
    """On default-039's cycle, far starts: scaling each command to max_speed on its own
    lets the consensus errors grow without end; bounding r instead (saturation =
    "switching") keeps eps_dot = -r_sat / Lambda, so every |eps_i| only shrinks, and no
    command needed scaling."""
    from swarm.core.graph import Graph

    g = Graph(CYCLE_A, np.eye(8)[0])
    rng = np.random.default_rng(1)
    x0 = rng.uniform(-40, 40, (8, 2))
    dt, steps = 0.02, 3000  # 60 s at 50 Hz, single integrator, no drift
    worst = {}
    for saturation in ("command", "switching"):
        gains = GainsConfig(inverse="centralised", max_speed=5.0, saturation=saturation)
        x = x0.copy()
        eps_max, saturated = [], 0
        for _ in range(steps):
            out = controller.swarm_control(g, gains, x, np.zeros((8, 2)), np.zeros((8, 2)),
                                           np.zeros((8, 2)))
            eps_max.append(np.abs(out.eps).max())
            saturated += int(out.saturated.any())
            x = x + out.u * dt
        worst[saturation] = (np.array(eps_max), saturated)
    runaway, _ = worst["command"]
    assert runaway[-1] > 2 * runaway[0]  # the runaway this design removes
    bounded, scaled = worst["switching"]
    assert np.all(np.diff(bounded) <= 1e-9), "some |eps| grew"
    assert bounded[-1] < bounded[0] - 10.0
    assert scaled == 0
    r_max = controller.switching_limit(g, GainsConfig(max_speed=5.0, saturation="switching"))
    lam = 1.774 * 2.85
    assert r_max == pytest.approx(lam * controller.SPEED_SHARE * 5.0 / (np.sqrt(2) * 7.0))


def test_one_common_scale_keeps_the_decoupling_and_every_command_within_max_speed():
    """saturation = "common": every agent's (Lambda H)^-1 term is scaled by one factor,
    so H (k v) = k r / Lambda: on default-039's cycle, where per-agent scaling runs away,
    every |eps_i| only shrinks, and no command exceeds max_speed (none is scaled)."""
    from swarm.core.graph import Graph

    g = Graph(CYCLE_A, np.eye(8)[0])
    rng = np.random.default_rng(1)
    x = rng.uniform(-40, 40, (8, 2))
    gains = GainsConfig(inverse="centralised", max_speed=5.0, saturation="common")
    drift = np.tile([0.5, -0.3], (8, 1))  # cancelled in full, whatever the scale
    eps_max, fastest = [], 0.0
    for _ in range(3000):  # 60 s at 50 Hz; the drift is the true one, so it cancels
        out = controller.swarm_control(g, gains, x, np.zeros((8, 2)), np.zeros((8, 2)), drift)
        eps_max.append(np.abs(out.eps).max())
        fastest = max(fastest, float(np.linalg.norm(out.u, axis=-1).max()))
        assert not out.saturated.any()
        x = x + (out.u + drift) * 0.02
    eps_max = np.array(eps_max)
    # Until the sliding regime (|eps| within a step's chatter of 0) no |eps| grows.
    reaching = eps_max > 1e-3
    assert np.all(np.diff(eps_max)[reaching[1:]] <= 1e-9), "some |eps| grew"
    assert eps_max[-1] < 1e-3 and fastest == pytest.approx(5.0, rel=1e-6)


def test_the_guard_bounds_a_saturated_agents_error_where_scaled_commands_run_away():
    """saturation = "guarded" on default-039's cycle, distributed Jacobi, a drift the
    controller cancels: per-agent scaling alone flies the swarm hundreds of metres from
    its fixed references; with the guard no agent gets farther than the guard radius
    (or its start, if that was farther) and the swarm converges on its references."""
    from swarm.core.graph import Graph

    g = Graph(CYCLE_A, np.eye(8)[0])
    x0 = np.random.default_rng(1).uniform(-40, 40, (8, 2))
    drift = np.tile([0.5, -0.3], (8, 1))
    farthest, final = {}, {}
    for saturation in ("command", "guarded"):
        gains = GainsConfig(inverse="distributed", max_speed=5.0, saturation=saturation,
                            guard_radius_m=20.0)
        x, v, worst = x0.copy(), None, 0.0
        for _ in range(3000):  # 60 s at 50 Hz
            out = controller.swarm_control(g, gains, x, np.zeros((8, 2)), np.zeros((8, 2)),
                                           drift, previous_jacobi=v)
            v = out.jacobi_term
            assert (np.linalg.norm(out.u, axis=-1) <= 5.0 * (1 + 1e-9)).all()
            x = x + (out.u + drift) * 0.02
            worst = max(worst, float(np.linalg.norm(x, axis=-1).max()))
        farthest[saturation], final[saturation] = worst, float(np.linalg.norm(x, axis=-1).max())
    start = float(np.linalg.norm(x0, axis=-1).max())
    assert farthest["command"] > 5 * start  # the runaway
    assert farthest["guarded"] <= max(20.0, start) + 5.0 * 0.02 * 2
    assert final["guarded"] < 1e-2


def test_the_guard_sends_only_saturated_outward_agents_beyond_the_radius_home():
    e = np.array([[30.0, 0.0], [30.0, 0.0], [5.0, 0.0], [30.0, 0.0]])
    u = np.array([[5.0, 0.0], [-5.0, 0.0], [5.0, 0.0], [3.0, 0.0]])  # outward, in, out, out
    rest = np.array([[0.0, 1.0]] * 4)
    scaled = np.array([True, True, True, False])
    out = controller.guard_outward(u, rest, e, scaled, 5.0, 10.0)
    # Row 0: outward, scaled, beyond 10 m -> straight home with the drift cancelled.
    np.testing.assert_allclose(out[0], controller.limit_norm(np.array([[-5.0, -1.0]]), 5.0)[0])
    assert np.linalg.norm(out[0]) == pytest.approx(5.0)
    assert (out[0] + rest[0]) @ e[0] < 0  # the tracking velocity points home
    # Inward (row 1), inside the radius (2), not scaled (3): the paper's command, unchanged.
    np.testing.assert_array_equal(out[1:], u[1:])


def test_common_scale_is_the_largest_that_fits_every_agent():
    v = np.array([[3.0, 4.0], [0.0, 0.0], [-6.0, 8.0]])
    rest = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]])
    k = controller.common_scale(v, rest, 5.0)
    assert k == pytest.approx(0.5)  # agent 3: |k v| = 10 k <= 5
    assert controller.common_scale(v * 0.1, rest, 5.0) == 1.0
    assert controller.common_scale(v, np.array([[6.0, 0.0]] * 3), 5.0) == 0.0


def test_the_one_agent_drift_in_floats_equals_the_batch_drift():
    from swarm.core.config import DynamicsConfig
    from swarm.core.dynamics import controller_drift, controller_drift_one

    rng = np.random.default_rng(3)
    for params in (DynamicsConfig(), DynamicsConfig(controller_drift="zero"),
                   DynamicsConfig(drift="zero"), DynamicsConfig(forcing_amplitude=0.3,
                                                                drift_gain=0.4)):
        for _ in range(20):
            x, t = rng.normal(0, 30, 2), float(rng.uniform(0, 100))
            batch = controller_drift(params, x[None], t)[0]
            assert controller_drift_one(params, float(x[0]), float(x[1]), t) == \
                pytest.approx(tuple(batch), abs=1e-12)


def test_agent_control_takes_lists_as_it_takes_arrays_and_refuses_ragged_neighbours():
    gains = GainsConfig()
    arrays = controller.agent_control(gains, 2.0, np.array([0.3, -0.2]), np.array([1.0, 0.5]),
                                      np.array([[0.1, 0.2], [-0.3, 0.0]]),
                                      np.array([[0.0, 0.1], [0.2, 0.2]]), np.array([0.1, 0.0]))
    lists = controller.agent_control(gains, 2.0, [0.3, -0.2], [1.0, 0.5],
                                     [[0.1, 0.2], [-0.3, 0.0]], [[0.0, 0.1], [0.2, 0.2]],
                                     (0.1, 0.0))
    for field in ("u", "eps", "s", "gamma", "jacobi_term"):
        np.testing.assert_array_equal(getattr(arrays, field), getattr(lists, field))
    with pytest.raises(ValueError, match="2 weights, 1 errors"):
        controller.agent_control(gains, 2.0, [0.3, -0.2], [1.0, 0.5], [[0.1, 0.2]],
                                 [[0.0, 0.1], [0.2, 0.2]], (0.1, 0.0))
