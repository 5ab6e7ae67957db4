"""The batch simulator against the paper's claims (measured, with stated accuracies)."""

import numpy as np
import pytest

from swarm.app.rundir import summary_of
from swarm.app.scenarios import load_scenario
from swarm.sim.simulator import simulate


@pytest.fixture(scope="module")
def consensus():
    return simulate(load_scenario("paper-consensus"))


def test_paper_consensus_from_far_away_starts(consensus):
    start = np.linalg.norm(consensus.positions[0] - consensus.source, axis=1)
    assert start.min() > 40.0  # far away
    s = summary_of(consensus)
    # The chirp disturbance is attenuated, not rejected (docs/architecture.md, "The paper's
    # numbers the code relies on"): steady error ~1 mm.
    assert s["final_tracking_error_m"] < 2e-3
    assert s["steady_tracking_error_max_m"] < 3e-3
    assert s["time_to_within_s"]["0.01"] is not None and s["time_to_within_s"]["0.01"] < 25.0


def test_paper_formation_holds_offsets():
    r = simulate(load_scenario("paper-formation"))
    final = r.positions[-1]
    rel = final - final[0]
    np.testing.assert_allclose(rel, r.offsets - r.offsets[0], atol=5e-3)


def test_only_the_safeguarded_gains_converge(consensus):
    # The same full scenario twice: as shipped (Gamma floor and velocity bound on) and
    # paper-exact (both off). From 50-70 m away Gamma = 1 - tanh^2 underflows to 0, the
    # switching term mu asinh(..) / Gamma is inf, and with no speed bound the run diverges.
    shipped = consensus.scenario
    assert shipped.gains.gamma_floor > 0.0 and shipped.gains.max_speed is not None
    exact_gains = shipped.gains.model_copy(update={"gamma_floor": 0.0, "max_speed": None})
    exact_sc = shipped.model_copy(update={"gains": exact_gains})
    with np.errstate(all="ignore"):
        exact = simulate(exact_sc)
    assert exact.times[-1] == pytest.approx(shipped.duration_s)
    assert consensus.times[-1] == pytest.approx(shipped.duration_s)

    assert summary_of(consensus)["final_tracking_error_m"] < 0.01
    with np.errstate(all="ignore"):
        start = np.linalg.norm(exact.positions[0] - exact.references[0], axis=1)
        final = np.linalg.norm(exact.positions[-1] - exact.references[-1], axis=1)
    final = np.nan_to_num(final, nan=np.inf)
    # No agent gets anywhere near the reference: each one diverges or stalls, and ends
    # more than 1 m off and no nearer than half its starting distance.
    assert np.all(final > 1.0), final
    assert np.all(final > 0.5 * start), (start, final)


def test_robust_to_unmodelled_drift():
    sc = load_scenario("paper-consensus")
    dyn = sc.dynamics.model_copy(update={"controller_drift": "zero"})
    s = summary_of(simulate(sc.model_copy(update={"dynamics": dyn})))
    # f (up to 1.1 m/s per axis) is then a disturbance: attenuated by the gain mu*w = 10/s.
    assert s["steady_tracking_error_max_m"] < 0.2


def test_plume_consensus_gathers_near_the_source():
    r = simulate(load_scenario("plume-consensus"))
    s = summary_of(r)
    assert max(s["final_distance_to_source_m"]) < 2.0
    assert s["first_time_all_within_radius_s"] is not None


def test_same_seed_identical_other_seed_differs():
    sc = load_scenario("plume-consensus", duration_s=15.0)
    a = simulate(sc)
    b = simulate(sc)
    c = simulate(sc.model_copy(update={"seed": sc.seed + 1}))
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.concentration, b.concentration)
    assert not np.array_equal(a.positions, c.positions)
