"""The infotaxis baselines get paper-consensus+'s advantages where they are not the method
(pure; swarm.policy.infotaxis, swarm.policy.registry)."""

import numpy as np
import pytest

from swarm.app.scenarios import load_scenario
from swarm.core.graph import padded_in_neighbours
from swarm.core.methods import InfotaxisParams, MethodParams
from swarm.policy.base import Heard, Observation, Published, hears_both_ways
from swarm.policy.infotaxis import cell_offsets, infotaxis_initial, infotaxis_step
from swarm.policy.registry import make_policy

NORTH = np.array([1.0, 0.0])  # the wind blows toward north: upwind is south


def obs(t, x, detected, wind=NORTH, dt=0.25):
    x = np.atleast_2d(np.array(x, float))
    n = x.shape[0]
    index, padded = padded_in_neighbours(np.zeros((n, n), bool))
    det = np.broadcast_to(np.array(detected, bool), (n,)).copy()
    return Observation(t=t, positions=x, readings=np.where(det, 0.1, 0.0), detected=det,
                       wind=np.tile(wind, (n, 1)), sensing_dt=dt,
                       heard=Heard.gather(Published.nothing(n), index, padded),
                       offsets=np.zeros((n, 2)))


@pytest.mark.parametrize("wind_deg", [0.0, 30.0, 45.0, 110.0, 225.0])
def test_the_default_belief_holds_every_source_a_set_can_draw(wind_deg):
    policy = make_policy("infotaxis", load_scenario("plume-consensus"))
    start = np.array([[12.0, -7.0]])
    a = np.radians(wind_deg)
    wind = np.array([np.cos(a), np.sin(a)])  # toward where the air moves
    state = policy.initial(start, 0.25, np.random.default_rng(0))
    state, _ = policy.step(state, obs(0.0, start, False, wind=wind), np.random.default_rng(0))
    cells = cell_offsets(policy.params) + state.centre[0]
    half = policy.params.resolution_m / 2.0
    # The sets draw sources up to 80 m from the group's centre (starts within 12 m of it),
    # up to 90 deg off the downwind axis: upwind or crosswind of the agent, within 92 m.
    for off in np.radians(np.arange(-90.0, 91.0, 10.0)):
        for r in (10.0, 50.0, 92.0):
            b = np.pi + a + off  # from the agent toward the source
            source = start[0] + r * np.array([np.cos(b), np.sin(b)])
            inside = np.all(np.abs(cells - source) <= half + 1e-9, axis=1)
            assert inside.any(), f"no cell holds a source {r} m at {np.degrees(off):.0f} deg"
            assert state.posterior[0, inside].max() > 0.0


def test_a_cell_once_at_the_floor_recovers_when_readings_favour_it():
    params = InfotaxisParams(domain_m=60.0, resolution_m=1.0, speed=3.0)
    x_a = np.array([[0.0, 0.0]])
    state = infotaxis_initial(x_a, params)
    cells = cell_offsets(params)
    t = 0.0
    for _ in range(200):  # detections at A: the mass piles up upwind (south) of it
        state, _ = infotaxis_step(state, obs(t, x_a, True), params, cooperative=False)
        t += 0.25
    cells = cells + state.centre[0]
    other = int(np.argmin(np.linalg.norm(cells - np.array([-10.0, 20.0]), axis=1)))
    low = state.posterior[0, other]
    assert low <= 1e-9 * state.posterior[0].max()  # as good as ruled out
    assert low > 0.0  # but floored, not zeroed
    x_b = np.array([[-4.0, 20.0]])  # 6 m downwind of the other cell
    for _ in range(400):  # detections there, and none at A
        state, _ = infotaxis_step(state, obs(t, x_b, True), params, cooperative=False)
        state, _ = infotaxis_step(state, obs(t + 0.125, x_a, False), params, cooperative=False)
        t += 0.25
    upwind_of_b = (np.abs(cells[:, 1] - 20.0) <= 3.0) & (cells[:, 0] < -4.0)
    assert state.posterior[0, upwind_of_b].sum() > 0.9
    assert state.posterior[0, other] > 1e-3


def test_the_coop_form_hears_both_ways_as_the_variant_does():
    sc = load_scenario("plume-consensus")
    assert hears_both_ways(make_policy("infotaxis-coop", sc))
    assert not hears_both_ways(make_policy("infotaxis", sc))
    assert hears_both_ways(make_policy("paper-consensus+", sc,
                                       MethodParams(paper_plus={"share_both_ways": True})))


def test_infotaxis_flies_at_the_variants_speed_cap_unless_told_otherwise():
    sc = load_scenario("plume-consensus")
    assert make_policy("infotaxis", sc).params.speed == sc.gains.max_speed == 5.0
    given = MethodParams(infotaxis=InfotaxisParams(speed=2.5))
    assert make_policy("infotaxis-coop", sc, given).params.speed == 2.5
    capless = sc.model_copy(update={"gains": sc.gains.model_copy(update={"max_speed": None})})
    with pytest.raises(ValueError, match="infotaxis.speed"):
        make_policy("infotaxis", capless)
