"""The actions core on the simulated teleoperated trajectories: segmentation against the marks,
DBSCAN on the 30-D features, the 6x5 matrix's policies, the channel map, bad streams."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.cluster import DBSCAN
from sklearn.metrics import adjusted_rand_score
from sklearn.neighbors import NearestNeighbors

from services.actions.channels import ChannelMap
from services.actions.features import MAX_SUBACTIONS, extract, feature_matrix, merge_shortest
from services.actions.pipeline import ActionPipeline
from services.actions.subactions import boundaries_agree, split_automatic, split_by_marks
from services.simulator.trajectories import ACTIONS, SUBACTIONS, simulate_action, split_into_chunks

#: Agreement of two splits: same number of subactions and every boundary within this many seconds.
#: The operator's mark precedes the motion by up to 0.25 s; the detected onset trails the motion's
#: start by the time the speed needs to pass the low threshold (about 0.1 s).
TOLERANCE_S = 0.5


def _features(seed: int, n_per_action: int, use_marks: bool) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X, y = [], []
    for i in range(n_per_action * len(ACTIONS)):
        a = i % len(ACTIONS)
        tr = simulate_action(ACTIONS[a], rng)
        X.append(extract(tr.t, tr.channels, tr.subaction, use_marks=use_marks).vector)
        y.append(a)
    return np.asarray(X), np.asarray(y)


def channel_scaled(X: np.ndarray) -> np.ndarray:
    """Each of the five columns divided by its standard deviation pooled over all six rows and all
    actions, so that m, rad, m/s and the 0/1 gripper flag weigh alike (one scale per channel,
    not per cell: a cell that is zero for most actions would otherwise be blown up)."""
    M = X.reshape(len(X), MAX_SUBACTIONS, 5)
    sd = M.reshape(-1, 5).std(axis=0)
    sd[sd == 0] = 1.0
    return (M / sd).reshape(len(X), -1)


def test_simulated_trajectories_follow_the_contract_and_the_seed():
    for action in ACTIONS:
        a = simulate_action(action, np.random.default_rng(7))
        b = simulate_action(action, np.random.default_rng(7))
        c = simulate_action(action, np.random.default_rng(8))
        assert set(a.channels) == {"torso_lift", "arm_flex", "wrist_roll", "base_velocity", "gripper_closing"}
        assert all(v.shape == a.t.shape and v.dtype == np.float64 for v in a.channels.values())
        assert np.all(np.diff(a.t) > 0) and a.rate_hz == pytest.approx(50.0)
        assert set(np.unique(a.channels["gripper_closing"])) <= {0.0, 1.0}
        assert np.array_equal(np.unique(a.subaction), np.arange(len(SUBACTIONS[action])))
        assert np.all(np.diff(a.subaction) >= 0)
        np.testing.assert_array_equal(a.channels["arm_flex"], b.channels["arm_flex"])
        assert a.t.size != c.t.size or not np.array_equal(a.channels["arm_flex"], c.channels["arm_flex"])
    chunks = split_into_chunks(simulate_action("move", np.random.default_rng(1)), 0.7)
    assert [c["end"] for c in chunks].count(True) == 1 and chunks[-1]["end"]
    assert [c["seq"] for c in chunks] == list(range(len(chunks)))
    assert np.all(np.diff(np.concatenate([c["t"] for c in chunks])) > 0)


def test_operator_variability_is_present():
    """Durations and amplitudes vary as a human's would; a test on identical strokes proves nothing."""
    rng = np.random.default_rng(11)
    trs = [simulate_action("lift up", rng) for _ in range(40)]
    durations = np.array([tr.t[-1] - tr.t[0] for tr in trs])
    lifts = np.array([tr.channels["torso_lift"][-1] - tr.channels["torso_lift"][0] for tr in trs])
    assert durations.std() / durations.mean() > 0.1 and durations.max() / durations.min() > 1.4
    assert lifts.std() / lifts.mean() > 0.2 and lifts.max() / lifts.min() > 2.0


def test_automatic_segmentation_agrees_with_the_marks_on_95_percent():
    rng = np.random.default_rng(2024)
    agree, total = 0, 0
    per_action = {a: [0, 0] for a in ACTIONS}
    for i in range(400):
        action = ACTIONS[i % len(ACTIONS)]
        tr = simulate_action(action, rng)
        auto = split_automatic(tr.t, tr.channels)
        marks = split_by_marks(tr.subaction)
        ok = boundaries_agree(tr.t, auto, marks, TOLERANCE_S)
        agree += ok
        total += 1
        per_action[action][0] += ok
        per_action[action][1] += 1
    rate = agree / total
    assert rate >= 0.95, (rate, per_action)
    assert all(ok / n >= 0.9 for ok, n in per_action.values()), per_action


def test_thresholds_adapt_to_a_noisier_robot():
    """Three times the encoder noise: fixed thresholds would see phantom motions (about 0.4 of
    the splits agreed in a run without adaptation); the noise-raised thresholds keep >= 95 %."""
    from services.actions.subactions import SegmentationParams, effective_thresholds

    rng = np.random.default_rng(77)
    fixed = SegmentationParams(noise_high=0.0, noise_low=0.0)
    agree = agree_fixed = 0
    n = 100
    for i in range(n):
        tr = simulate_action(ACTIONS[i % len(ACTIONS)], rng, noise_scale=3.0)
        marks = split_by_marks(tr.subaction)
        agree += boundaries_agree(tr.t, split_automatic(tr.t, tr.channels), marks, TOLERANCE_S)
        agree_fixed += boundaries_agree(tr.t, split_automatic(tr.t, tr.channels, fixed), marks, TOLERANCE_S)
    assert agree / n >= 0.95 and agree_fixed / n < 0.8, (agree, agree_fixed)
    # At the default noise the configured thresholds stand.
    tr = simulate_action("move", np.random.default_rng(0))
    assert effective_thresholds(tr.t, tr.channels, SegmentationParams()) == SegmentationParams().thresholds


@pytest.mark.parametrize("use_marks", [False, True], ids=["automatic", "marks"])
@pytest.mark.parametrize("seed", [5, 6])
def test_dbscan_recovers_the_five_actions(seed, use_marks):
    """The paper's setting, 25 executions of each action. Rule: channel scaling (above);
    eps = 2.75 x the median distance to the 5th nearest neighbour; min_samples = 5."""
    X, y = _features(seed, 25, use_marks)
    Z = channel_scaled(X)
    kdist = NearestNeighbors(n_neighbors=5).fit(Z).kneighbors(Z)[0][:, -1]
    labels = DBSCAN(eps=2.75 * float(np.median(kdist)), min_samples=5).fit_predict(Z)
    ari = adjusted_rand_score(y, labels)
    assert ari >= 0.95, ari
    assert len(set(labels) - {-1}) == 5


def test_matrix_columns_describe_each_subaction():
    tr = simulate_action("move", np.random.default_rng(3), noise=False)
    f = extract(tr.t, tr.channels, tr.subaction)
    m = f.matrix
    assert f.n_subactions == 5 and f.source == "marks"
    assert m[0, 1] < -0.8                            # arm down
    assert m[1, 4] == 1.0 and m[[0, 2, 3, 4], 4].sum() == 0   # the gripper closes in subaction 1 only
    assert m[2, 0] > 0.09 and m[4, 0] < -0.03         # torso up, later down
    assert m[3, 3] > 0.03                            # base forward (mean m/s)
    assert np.all(m[5] == 0)                         # padded row
    # Changes add up to the whole action's change (end minus start of each subaction).
    for j, name in enumerate(("torso_lift", "arm_flex", "wrist_roll")):
        x = tr.channels[name]
        assert m[:, j].sum() == pytest.approx(x[-1] - x[0], abs=1e-3)
    assert f.vector.dtype == np.float32 and f.vector.shape == (30,)


def test_more_than_six_subactions_merge_the_shortest_adjacent_pair():
    t = np.arange(1000) * 0.01
    starts = np.array([0, 100, 150, 400, 500, 520, 700, 900])     # 8 subactions
    kept = merge_shortest(t, starts)
    assert len(kept) == 6
    # Pair spans (s): 0-150 1.5, 100-400 3.0, 150-500 3.5, 400-520 1.2, 500-700 2.0, 520-900 3.8,
    # 700-end 3.0: first 400-520 merges (boundary 500 goes), then 0-150 (boundary 100 goes).
    assert list(kept) == [0, 150, 400, 520, 700, 900]
    channels = {"torso_lift": np.linspace(0, 0.3, 1000), "arm_flex": np.zeros(1000), "wrist_roll": np.zeros(1000),
                "base_velocity": np.zeros(1000), "gripper_closing": np.zeros(1000)}
    m = feature_matrix(t, channels, kept)
    assert m[:, 0].sum() == pytest.approx(0.3, abs=2e-3)
    with pytest.raises(ValueError):
        feature_matrix(t, channels, starts)


def test_a_still_stream_has_no_subaction():
    rng = np.random.default_rng(0)
    t = np.arange(300) * 0.02
    channels = {c: rng.normal(0, 0.002, 300) for c in ("torso_lift", "arm_flex", "wrist_roll", "base_velocity")}
    channels["gripper_closing"] = np.zeros(300)
    f = extract(t, channels)
    assert f.n_subactions == 0 and not f.vector.any()


def _hsr_stream(tr) -> dict[str, np.ndarray]:
    """The simulated action as an HSR driver would name it (the hand's opening angle, not a flag)."""
    hand = 1.0 - np.cumsum(tr.channels["gripper_closing"]) * (0.8 / 50.0)
    return {"arm_lift_joint": tr.channels["torso_lift"], "arm_flex_joint": tr.channels["arm_flex"],
            "wrist_roll_joint": tr.channels["wrist_roll"], "odom_linear_x": tr.channels["base_velocity"],
            "hand_motor_joint": hand, "head_tilt_joint": np.zeros_like(hand)}


def test_channel_map_is_configuration():
    tr = simulate_action("pull", np.random.default_rng(4))
    direct = ActionPipeline(use_marks=False).run(tr.t, tr.channels).feature
    hsr = ActionPipeline(ChannelMap.builtin("hsr"), use_marks=False).run(tr.t, _hsr_stream(tr)).feature
    assert hsr.n_subactions == direct.n_subactions == 3
    # "closing" derived from the hand's angle starts a sample or two off the flag's edge.
    assert np.all(np.abs(tr.t[hsr.starts] - tr.t[direct.starts]) <= 0.1)
    np.testing.assert_allclose(hsr.matrix[:, :4], direct.matrix[:, :4], atol=0.01)
    assert list(hsr.matrix[:, 4]) == list(direct.matrix[:, 4])
    custom = ChannelMap({"arm_flex": {"source": "shoulder", "scale": -1.0}, "torso_lift": "lift"})
    assert custom.sources()["arm_flex"] == "shoulder" and custom.sources()["wrist_roll"] == "wrist_roll"
    for bad in ({"elbow": "x"}, {"arm_flex": {"scale": 2}}, {"arm_flex": {"source": "a", "derive": "integral"}},
                {"arm_flex": {"source": "a", "gain": 1}}):
        with pytest.raises(ValueError):
            ChannelMap(bad)


def test_channel_map_from_json_file(tmp_path):
    path = tmp_path / "robot.json"
    path.write_text('{"base_velocity": {"source": "odom_x", "derive": "rate"}}')
    cmap = ChannelMap.from_json(path)
    t = np.arange(200) * 0.02
    odom_x = 0.1 * t                              # the base drives at 0.1 m/s
    out = cmap.apply(t, {"odom_x": odom_x, "torso_lift": t * 0, "arm_flex": t * 0, "wrist_roll": t * 0,
                         "gripper_closing": t * 0})
    assert np.allclose(out["base_velocity"], 0.1)


def test_bad_streams_raise_value_errors_naming_the_problem():
    tr = simulate_action("grab", np.random.default_rng(9))
    p = ActionPipeline()
    missing = {k: v for k, v in tr.channels.items() if k != "wrist_roll"}
    with pytest.raises(ValueError, match="wrist_roll"):
        p.run(tr.t, missing)
    short = dict(tr.channels, arm_flex=tr.channels["arm_flex"][:-3])
    with pytest.raises(ValueError, match="arm_flex"):
        p.run(tr.t, short)
    nan = dict(tr.channels, torso_lift=np.full(tr.t.size, np.nan))
    with pytest.raises(ValueError, match="NaN"):
        p.run(tr.t, nan)
    with pytest.raises(ValueError, match="increasing"):
        p.run(tr.t[::-1].copy(), tr.channels)
    with pytest.raises(ValueError, match="marks"):
        p.run(tr.t, tr.channels, tr.subaction[:-1])


def test_dropped_samples_are_interpolated():
    tr = simulate_action("lift up", np.random.default_rng(10))
    clean = ActionPipeline().run(tr.t, tr.channels, tr.subaction).feature
    holes = {k: v.copy() for k, v in tr.channels.items()}
    rng = np.random.default_rng(0)
    for v in holes.values():
        v[rng.choice(v.size, v.size // 20, replace=False)] = np.nan
    result = ActionPipeline().run(tr.t, holes, tr.subaction)
    assert len(result.notes) == 5 and all("NaN" in n for n in result.notes)
    np.testing.assert_allclose(result.feature.vector, clean.vector, atol=0.02)
