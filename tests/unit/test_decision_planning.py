import numpy as np

from swarm.core import decision, planning


def test_oscillation_centre_and_psi_follow_the_equations():
    xl = np.array([[2.0, 0.0]])
    xg = np.array([[0.0, 4.0]])
    p = decision.oscillation_centre(xl, xg, 0.25, 0.75)
    np.testing.assert_allclose(p, [[0.5, 3.0]])
    q = np.array([[10.0, 10.0]])
    np.testing.assert_allclose(decision.predicted_source(p, q, 0.5), [[5.25, 6.5]])
    # no wind clue yet: psi = p; no neighbour clue: x_g falls back to x_l
    np.testing.assert_allclose(decision.predicted_source(p, np.full((1, 2), np.nan), 0.5), p)
    np.testing.assert_allclose(
        decision.oscillation_centre(xl, np.full((1, 2), np.nan), 0.25, 0.25), xl
    )


def test_back_propagation_with_constant_wind_is_the_mean_release_delay():
    # wind 1 m/s north for 10 samples of 0.5 s: delays 0.5..5 s, mean 2.75 s
    hist = np.tile([1.0, 0.0], (1, 10, 1))
    q = decision.back_propagated_source(np.array([[20.0, 1.0]]), hist, np.array([10]), 0.5)
    np.testing.assert_allclose(q, [[20.0 - 2.75, 1.0]])
    # only the valid part of the history counts
    q3 = decision.back_propagated_source(np.array([[20.0, 1.0]]), hist, np.array([3]), 0.5)
    np.testing.assert_allclose(q3, [[20.0 - 1.0, 1.0]])


def test_bests_use_detections_and_only_masked_neighbours():
    st = decision.initial_decision(2, 4)
    pos = np.array([[1.0, 1.0], [5.0, 5.0]])
    st = decision.update_personal_best(st, pos, np.array([0.5, 9.0]), np.array([True, False]))
    np.testing.assert_allclose(st.best_position[0], [1.0, 1.0])
    assert np.isnan(st.best_position[1]).all()  # sub-threshold reading is not a clue
    cand_pos = np.array([[[0, 0], [7, 7]], [[3, 3], [0, 0]]], dtype=float)
    cand_val = np.array([[0.0, 8.0], [2.0, 0.0]])
    mask = np.array([[False, False], [True, False]])  # agent 1 hears nobody; 2 hears 1
    st = decision.update_neighbourhood_best(st, cand_pos, cand_val, mask)
    assert np.isnan(st.neighbourhood_best_position[0]).all()
    np.testing.assert_allclose(st.neighbourhood_best_position[1], [3.0, 3.0])
    # a worse candidate later does not replace it
    st = decision.update_neighbourhood_best(st, cand_pos, cand_val * 0.1, mask)
    np.testing.assert_allclose(st.neighbourhood_best_value[1], 2.0)


def test_decide_spreads_detection_time_along_the_graph():
    st = decision.initial_decision(2, 4)
    common = dict(positions=np.zeros((2, 2)), readings=np.zeros(2), wind=np.ones((2, 2)),
                  sensing_dt=0.5, c1=0.5, alpha1=0.25, alpha2=0.25, estimate_smoothing=0.3,
                  candidate_positions=np.full((2, 2, 2), np.nan),
                  candidate_values=np.full((2, 2), -np.inf),
                  candidate_mask=np.array([[False, False], [True, False]]))
    st, psi = decision.decide(st, t=1.0, detected=np.array([True, False]),
                              heard_detection_times=np.full((2, 2), np.nan), **common)
    np.testing.assert_allclose(st.last_detection_time, [1.0, np.nan])
    assert np.isfinite(psi[0]).all() and np.isnan(psi[1]).all()
    heard = np.tile(st.last_detection_time, (2, 1))
    st, _ = decision.decide(st, t=1.5, detected=np.array([False, False]),
                            heard_detection_times=heard, **common)
    np.testing.assert_allclose(st.last_detection_time, [1.0, 1.0])


def test_planning_chooses_surge_cast_search_as_specified():
    rng = np.random.default_rng(0)
    pos = np.array([[10.0, 0.0], [10.0, 0.0], [10.0, 0.0], [10.0, 0.0]])
    pred = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [np.nan, np.nan]])
    detected = np.array([True, False, False, False])
    since = np.array([0.0, 3.0, 30.0, 30.0])
    target, modes = planning.plan(pos, pred, detected, since, 10.0, 0.0, np.array([1.0, 2.0]),
                                  rng)
    assert modes.tolist() == [planning.SURGE, planning.CAST, planning.SEARCH, planning.SEARCH]
    np.testing.assert_allclose(target[0], [0.0, 0.0])  # surge: go to the predicted source
    np.testing.assert_allclose(target[1], [5.0, 0.0])  # cast: the midpoint
    np.testing.assert_allclose(target[2], [1.0, 2.0])  # search: x_s + phi (sigma 0)
    np.testing.assert_allclose(target[3], [11.0, 2.0])  # no clue at all: from its own position


def test_search_randomness_is_seeded():
    args = (np.zeros((3, 2)), np.zeros((3, 2)), np.zeros(3, bool), np.full(3, 99.0), 10.0, 5.0,
            np.zeros(2))
    a, _ = planning.plan(*args, np.random.default_rng(4))
    b, _ = planning.plan(*args, np.random.default_rng(4))
    c, _ = planning.plan(*args, np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert np.std(a) > 1.0


def test_pso_step_is_the_paper_update():
    x = np.array([[0.0, 0.0]])
    v = np.array([[1.0, 0.0]])
    xn, vn = decision.pso_step(x, v, np.array([[4.0, 0.0]]), np.array([[0.0, 8.0]]), 0.5,
                               0.25, 0.25)
    np.testing.assert_allclose(vn, [[0.5 + 1.0, 2.0]])
    np.testing.assert_allclose(xn, x + vn)
