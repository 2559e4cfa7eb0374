"""sim.calibrate: the fit recovers known parameters, the fit file is validated, the fitted rendered sensor follows it."""

from __future__ import annotations

import functools
import json
import math

import numpy as np
import pytest
from scipy.special import ndtr, stdtrit

from sg.core import skeleton as sk
from sim.calibrate import FOUND_ROWS, fit_document, fit_pairs, main
from sim.sensors import FIT_PARTS, PoseNoiseConfig, SensorError, load_fit

TRUE = {"a": 1.0, "b": -1.5, "dof": 4.0, "scale_25": 3.0, "c1": -0.8, "ar1": 0.7, "swap": 0.05, "nose_bias": (2.0, -1.0),
        "shared": 0.5}


def _synthetic_pairs(clips: int = 60, frames: int = 30, seed: int = 0) -> dict:
    """Pairs drawn from the fitted model's own form with the parameters in TRUE (every point in frame and visible)."""
    rng = np.random.default_rng(seed)
    n = clips * frames
    clip = np.repeat(np.arange(clips), frames).astype(np.int32)
    frame = np.tile(np.arange(frames), clips).astype(np.int32)
    dist = np.repeat(rng.uniform(1.5, 4.0, clips), frames)
    truth = np.zeros((n, sk.NUM_WHOLEBODY, 2))
    truth[:] = rng.uniform([250, 100], [390, 400], (sk.NUM_WHOLEBODY, 2))
    truth[:, sk.LEFT_HAND] = rng.uniform([420, 200], [460, 240], (21, 2))    # the hands well apart
    truth[:, sk.RIGHT_HAND] = rng.uniform([180, 200], [220, 240], (21, 2))
    # errors: AR(1) normal scores within a clip, through the t quantile, scaled by distance
    z = rng.normal(size=(n, sk.NUM_WHOLEBODY, 2))
    for sl in (sk.BODY, sk.FEET, sk.FACE, sk.LEFT_HAND, sk.RIGHT_HAND):   # each part's points share part of it
        z[:, sl] = math.sqrt(1 - TRUE["shared"]) * z[:, sl] + math.sqrt(TRUE["shared"]) * rng.normal(size=(n, 1, 2))
    for k in range(1, frames):
        rows = frame == k
        z[rows] = TRUE["ar1"] * z[np.flatnonzero(rows) - 1] + math.sqrt(1 - TRUE["ar1"] ** 2) * z[rows]
    scale = TRUE["scale_25"] * (dist / 2.5) ** TRUE["c1"]
    err = scale[:, None, None] * stdtrit(TRUE["dof"], ndtr(z))
    err[:, 0] += scale[:, None] * np.array(TRUE["nose_bias"])   # one point sits off, in units of the scale
    p = 1 / (1 + np.exp(-(TRUE["a"] + TRUE["b"] * (dist - 2.5))))
    found = np.ones((n, len(FOUND_ROWS)), dtype=bool)
    found[:, 3] = rng.random(n) < p
    found[:, 4] = rng.random(n) < p
    base = truth.copy()
    swapped = found[:, 3] & (rng.random(n) < TRUE["swap"])
    base[np.ix_(swapped, np.arange(sk.LEFT_HAND.start, sk.LEFT_HAND.stop))] = truth[swapped][:, sk.RIGHT_HAND]
    estimate = base + err
    mag = np.linalg.norm(err, axis=2)
    conf = np.clip(0.95 - 0.02 * mag, 0.05, 1.0)   # confidence falls with the error
    for r, sl in ((3, sk.LEFT_HAND), (4, sk.RIGHT_HAND)):
        conf[~found[:, r], sl] = 0.0
    ones = np.ones((n, sk.NUM_WHOLEBODY), dtype=bool)
    return {"truth": truth.astype(np.float32), "estimate": estimate.astype(np.float32), "conf": conf.astype(np.float32),
            "visible": ones, "in_frame": ones, "found": found, "distance": dist.astype(np.float32),
            "clip": clip, "frame": frame}


def test_the_fit_recovers_known_parameters():
    fit, counts = fit_pairs(_synthetic_pairs())
    for part in ("body", "hands"):
        e = fit["parts"][part]["error"]
        assert e["dof"] == pytest.approx(TRUE["dof"], rel=0.2), part
        assert math.exp(e["scale_log"][0]) == pytest.approx(TRUE["scale_25"], rel=0.05), part
        assert e["scale_log"][1] == pytest.approx(TRUE["c1"], abs=0.08), part
        assert e["ar1"] == pytest.approx(TRUE["ar1"], abs=0.05), part
        assert e["shared"] == pytest.approx(TRUE["shared"], abs=0.06), part
    assert fit["parts"]["body"]["error"]["point_bias"][0] == pytest.approx(TRUE["nose_bias"], abs=0.25)
    assert np.abs(fit["parts"]["body"]["error"]["point_bias"][1:]).max() < 0.2
    det = fit["parts"]["hands"]["detection"]
    centres = np.array(det["distance_m"])
    logistic = 1 / (1 + np.exp(-(TRUE["a"] + TRUE["b"] * (centres - 2.5))))
    assert np.allclose(det["rate"], logistic, atol=0.08)    # per 0.5 m bin: the curve's value near its centre
    assert det["rate"][0] > det["rate"][-1] + 0.4
    assert min(fit["parts"]["body"]["detection"]["rate"]) > 0.99   # always found
    assert fit["hands"]["swap_rate"] == pytest.approx(TRUE["swap"] / 2, abs=0.015)   # left hands only: half the hand-frames
    # misses drawn frame by frame, one rate for every clip at a distance: little spread between people is fitted
    assert det["person_sigma"] < 1.0 and det["miss_fit"]["observed"]["series"] == 120
    conf = fit["parts"]["body"]["confidence"]
    assert conf["mean"][0] > conf["mean"][-1]                 # confidence falls with the error bin ...
    lo = conf["edges_px"][0] / 2
    assert conf["mean"][0] == pytest.approx(0.95 - 0.02 * lo, abs=0.03)   # ... at the generated slope
    assert counts["body"]["points"] == 60 * 30 * 17


def test_the_fit_recovers_hand_detection_that_depends_on_where_the_hand_is_held():
    from sim.calibrate import HEIGHT_EDGES
    from sim.sensors import wrist_height

    pairs = _synthetic_pairs(clips=40, frames=30, seed=2)
    rng = np.random.default_rng(5)
    n = len(pairs["distance"])
    truth = pairs["truth"].astype(np.float64)
    for side, (w, s, h) in (("left", (sk.LEFT_WRIST, sk.LEFT_SHOULDER, sk.LEFT_HIP)),
                            ("right", (sk.RIGHT_WRIST, sk.RIGHT_SHOULDER, sk.RIGHT_HIP))):
        truth[:, s, 1], truth[:, h, 1] = 150.0, 300.0
        truth[:, w, 1] = 150.0 + 150.0 * rng.uniform(-0.5, 1.3, n)      # the wrist anywhere from above the shoulder
    pairs["truth"] = truth.astype(np.float32)                            # to below the hip
    for row, side in ((3, "left"), (4, "right")):
        height = wrist_height(pairs["truth"], side)
        p = np.where((height >= 0.5) & (height < 0.8), 0.3, 0.9)        # missed in front of the mid-torso
        pairs["found"][:, row] = rng.random(n) < p
    det = fit_pairs(pairs)[0]["parts"]["hands"]["detection"]
    assert det["height_edges"] == list(HEIGHT_EDGES) == [0.0, 0.5, 0.8]
    factor = np.array(det["height_factor"])
    overall = np.mean(pairs["found"][:, 3:5])
    np.testing.assert_allclose(factor * overall, [0.9, 0.9, 0.3, 0.9], atol=0.06)
    assert "height_factor" not in fit_pairs(pairs)[0]["parts"]["body"]["detection"]   # the body: by distance only


def test_the_fit_recovers_hand_detection_that_falls_as_the_torso_turns_away():
    from sim.calibrate import FACING_EDGES

    pairs = _synthetic_pairs(clips=60, frames=30, seed=3)
    rng = np.random.default_rng(6)
    n = len(pairs["distance"])
    pairs["torso_facing"] = np.repeat(rng.uniform(-0.6, 0.6, 60), 30).astype(np.float32)   # one turn per clip
    rate = np.where(np.abs(pairs["torso_facing"]) < 0.2, 0.95, np.where(np.abs(pairs["torso_facing"]) < 0.4, 0.8, 0.5))
    for row in (3, 4):
        pairs["found"][:, row] = rng.random(n) < rate
    det = fit_pairs(pairs)[0]["parts"]["hands"]["detection"]
    assert det["facing_edges"] == list(FACING_EDGES) == [0.2, 0.4]
    overall = np.mean(pairs["found"][:, 3:5])
    np.testing.assert_allclose(np.array(det["facing_factor"]) * overall, [0.95, 0.8, 0.5], atol=0.05)
    pairs["facing"] = pairs.pop("torso_facing")        # older pairs: the placement's facing stands in
    assert fit_pairs(pairs)[0]["parts"]["hands"]["detection"]["facing_factor"] == det["facing_factor"]
    del pairs["facing"]
    assert "facing_factor" not in fit_pairs(pairs)[0]["parts"]["hands"]["detection"]   # nothing to fit it on


def test_factors_fitted_together_do_not_count_the_same_misses_twice():
    from sim.calibrate import fit_factors

    rng = np.random.default_rng(7)
    n = 20000
    a = rng.random(n)
    b = np.where(rng.random(n) < 0.8, a, rng.random(n))        # a second covariate that mostly repeats the first
    y = rng.random(n) < np.where(a < 0.5, 0.3, 0.9)               # only the first one matters
    f = fit_factors(np.full(n, 0.6), y, {"a": (a, [0.5]), "b": (b, [0.5])})
    model = 0.6 * np.array(f["a"])[(a >= 0.5).astype(int)] * np.array(f["b"])[(b >= 0.5).astype(int)]
    for cell in ((a < 0.5) & (b < 0.5), (a < 0.5) & (b >= 0.5), (a >= 0.5) & (b < 0.5), (a >= 0.5) & (b >= 0.5)):
        assert model[cell].mean() == pytest.approx(y[cell].mean(), abs=0.04)
    assert f["b"][1] / f["b"][0] < 1.3          # fitted alone, b would take a factor of 3 from a's misses
    capped = fit_factors(np.full(n, 0.9), y, {"a": (a, [0.5])})   # 0.9 * factor cannot exceed 1: it is capped
    assert np.minimum(1.0, 0.9 * np.array(capped["a"])[1]) == pytest.approx(y[a >= 0.5].mean(), abs=0.02)


def test_the_fit_recovers_hand_detection_that_depends_on_how_large_the_hand_looks():
    from sim.calibrate import SPAN_EDGES, hand_detection_by
    from sim.sensors import hand_span, validate_fit

    pairs = _synthetic_pairs(clips=60, frames=30, seed=4)
    rng = np.random.default_rng(8)
    truth = pairs["truth"].astype(np.float64)
    n = len(truth)
    truth[:, [sk.LEFT_SHOULDER, sk.RIGHT_SHOULDER], 1], truth[:, [sk.LEFT_HIP, sk.RIGHT_HIP], 1] = 150.0, 300.0
    for hand, side in ((sk.LEFT_HAND, "left"), (sk.RIGHT_HAND, "right")):   # each clip's hands at a size of its own
        centre = truth[:, hand].mean(1, keepdims=True)
        size = np.repeat(rng.uniform(0.25, 0.5, 60), 30) / hand_span(truth, side)
        truth[:, hand] = centre + (truth[:, hand] - centre) * size[:, None, None]
    pairs["truth"] = truth.astype(np.float32)
    for row, side in ((3, "left"), (4, "right")):
        pairs["found"][:, row] = rng.random(n) < np.where(hand_span(pairs["truth"], side) < 0.35, 0.3, 0.95)
    doc = fit_document(pairs, "tests")
    det = doc["parts"]["hands"]["detection"]
    assert det["span_edges"] == list(SPAN_EDGES)
    hands = validate_fit(doc).parts[3]
    observed = hand_detection_by(pairs, "span")
    for side, row in (("left", 3), ("right", 4)):
        span = hand_span(pairs["truth"], side)
        p = np.array([hands.detect_p(d, span=s) for d, s in zip(pairs["distance"], span)])
        b = np.searchsorted(SPAN_EDGES, span, side="right")
        for k in range(len(SPAN_EDGES) + 1):
            if np.sum(b == k) > 100:
                assert p[b == k].mean() == pytest.approx(pairs["found"][b == k, row].mean(), abs=0.08), (side, k)
    assert observed[0] < 0.4 and observed[-1] > 0.9


def test_hand_span_is_the_hand_box_over_the_torso_length():
    from sim.sensors import hand_span

    uv = np.zeros((sk.NUM_WHOLEBODY, 2))
    uv[[sk.LEFT_SHOULDER, sk.RIGHT_SHOULDER]] = [[100.0, 100.0], [140.0, 100.0]]
    uv[[sk.LEFT_HIP, sk.RIGHT_HIP]] = [[105.0, 300.0], [135.0, 300.0]]
    uv[sk.LEFT_HAND] = [60.0, 200.0]
    uv[sk.LEFT_HAND.start] = [0.0, 200.0]
    uv[sk.LEFT_HAND.start + 1] = [60.0, 280.0]             # a 60 x 80 px box: diagonal 100 px, torso 200 px
    assert hand_span(uv, "left") == pytest.approx(0.5)
    assert hand_span(np.stack([uv, uv]), "left").shape == (2,)


def test_clips_are_counted_by_how_often_their_hand_was_found():
    from sim.calibrate import clip_detection_histogram

    pairs = _synthetic_pairs(clips=4, frames=20, seed=5)
    pairs["found"][:, 3:5] = True
    pairs["found"][pairs["clip"] == 0, 3] = False                                 # a hand lost for the whole clip
    pairs["found"][(pairs["clip"] == 1) & (pairs["frame"] % 3 == 0), 4] = False   # found 13 frames of 20
    assert clip_detection_histogram(pairs) == [0.125, 0.0, 0.125, 0.0, 0.75]


def test_the_fitted_sensor_misses_hands_of_a_torso_turned_as_far_as_the_fit_says(tmp_path, standing_recording):
    from sim.world import PersonSpec, World, WorldConfig

    turned_missed = _fit_file(tmp_path, "turned.json", parts__hands__detection__facing_edges=[0.2, 0.4],
                              parts__hands__detection__facing_factor=[1.0, 1.0, 0.0])
    config = WorldConfig(noise=PoseNoiseConfig.from_fit(turned_missed), robot_dynamics=False, lidar=None, max_people=1)
    found = {}
    with World(config, seed=3) as world:
        for facing in (0.0, 0.5):
            world.reset([PersonSpec(standing_recording, 2.5, 0.0, facing=facing)], seed=3)
            conf = []
            for _ in range(4):
                world.step()
                conf.append(world.pose_estimator.pose_of(0).keypoints[sk.LEFT_HAND, 2])
            found[facing] = np.array(conf)
    assert np.all(found[0.0] > 0.0) and np.all(found[0.5] == 0.0)
    older = _fit_file(tmp_path, "older_f.json")                      # pairs without a facing give no factor
    assert "facing_factor" not in json.loads(older.read_text())["parts"]["hands"]["detection"]
    assert load_fit(older).parts[3].facing_edges == ()                 # and such a fit loads: no facing factor
    bad = _fit_file(tmp_path, "bad_f.json", parts__hands__detection__facing_edges=[0.2, 0.4],
                    parts__hands__detection__facing_factor=[1.0])
    with pytest.raises(SensorError, match=r"bad_f\.json: parts\.hands\.detection: field 'facing_factor'"):
        load_fit(bad)


def test_the_fitted_sensor_misses_a_hand_where_the_fit_says_it_is_held(tmp_path, standing_recording):
    # a person standing with the hands at the hips: wrist height about 1 on the torso
    low_missed = _fit_file(tmp_path, "low.json", parts__hands__detection__height_edges=[0.0, 0.5, 0.8],
                           parts__hands__detection__height_factor=[1.0, 1.0, 1.0, 0.0])
    mid_missed = _fit_file(tmp_path, "mid.json", parts__hands__detection__height_edges=[0.0, 0.5, 0.8],
                           parts__hands__detection__height_factor=[1.0, 1.0, 0.0, 1.0])
    _, low = _body_errors(PoseNoiseConfig.from_fit(low_missed), standing_recording, frames=4)
    _, mid = _body_errors(PoseNoiseConfig.from_fit(mid_missed), standing_recording, frames=4)
    assert np.all(low == 0.0) and np.all(mid > 0.0)
    older = _fit_file(tmp_path, "older.json", parts__hands__detection__height_edges=None,
                      parts__hands__detection__height_factor=None)
    assert load_fit(older).parts[3].height_edges == ()                 # fits made before: detection by distance only
    bad = _fit_file(tmp_path, "bad_h.json", parts__hands__detection__height_factor=[1.0, 1.0])
    with pytest.raises(SensorError, match=r"bad_h\.json: parts\.hands\.detection: field 'height_factor'"):
        load_fit(bad)


def test_the_fitted_sensor_misses_a_hand_it_sees_as_small_as_the_fit_says(tmp_path, standing_recording):
    small_missed = _fit_file(tmp_path, "small.json", parts__hands__detection__span_edges=[10.0],
                             parts__hands__detection__span_factor=[0.0, 1.0])    # every real hand is under 10
    large_missed = _fit_file(tmp_path, "large.json", parts__hands__detection__span_edges=[10.0],
                             parts__hands__detection__span_factor=[1.0, 0.0])
    _, small = _body_errors(PoseNoiseConfig.from_fit(small_missed), standing_recording, frames=4)
    _, large = _body_errors(PoseNoiseConfig.from_fit(large_missed), standing_recording, frames=4)
    assert np.all(small == 0.0) and np.all(large > 0.0)
    older = _fit_file(tmp_path, "older_s.json", parts__hands__detection__span_edges=None,
                      parts__hands__detection__span_factor=None)
    assert load_fit(older).parts[3].span_edges == ()                    # fits made before: no span factor
    bad = _fit_file(tmp_path, "bad_s.json", parts__hands__detection__span_edges=[0.4, 0.3],
                    parts__hands__detection__span_factor=[1.0, 1.0, 1.0])
    with pytest.raises(SensorError, match=r"bad_s\.json: parts\.hands\.detection: field 'span_edges' must increase"):
        load_fit(bad)


def test_a_hand_the_fitted_sensor_misses_is_reported_at_its_wrist_as_the_pixel_path_does(tmp_path, standing_recording):
    from sim.world import PersonSpec, World, WorldConfig

    missed = _fit_file(tmp_path, "low.json", parts__hands__detection__height_edges=[0.0, 0.5, 0.8],
                       parts__hands__detection__height_factor=[1.0, 1.0, 1.0, 0.0])
    config = WorldConfig(noise=PoseNoiseConfig.from_fit(missed), robot_dynamics=False, lidar=None, max_people=1)
    with World(config, seed=3) as world:
        world.reset([PersonSpec(standing_recording, 2.5, 0.0)], seed=3)
        for _ in range(3):
            world.step()
            kp = world.pose_estimator.pose_of(0).keypoints
            for hand, wrist in ((sk.LEFT_HAND, sk.LEFT_WRIST), (sk.RIGHT_HAND, sk.RIGHT_WRIST)):
                assert np.all(kp[hand, 2] == 0.0) and np.allclose(kp[hand, :2], kp[wrist, :2])
            assert np.all(kp[sk.FACE, 2] > 0.0) and np.ptp(kp[sk.FACE, 0]) > 5.0    # a found part keeps its shape


@functools.lru_cache(maxsize=1)
def _base_fit_text() -> str:
    """The fit of small synthetic pairs, made once: every _fit_file edits a fresh copy."""
    return json.dumps(fit_document(_synthetic_pairs(clips=8, frames=10), "tests"))


def _fit_file(tmp_path, name="fit.json", scale=2.0, rate=1.0, **edit):
    doc = json.loads(_base_fit_text())
    for part in FIT_PARTS:
        det = doc["parts"][part]["detection"]
        det.update(rate=[rate] * len(det["distance_m"]), out_of_frame=rate, loss_hazard=0.0, recovery=1.0,
                   flicker_share=0.0, person_sigma=0.0, person_shared=0.0)
        det.update({k: [1.0] * len(v) for k, v in det.items() if k.endswith("_factor")})   # no pose effect unless edited
        doc["parts"][part]["error"].update(dof=50.0, scale_log=[math.log(scale), 0.0], ar1=0.0,
                                           point_bias=[[0.0, 0.0]] * len(doc["parts"][part]["error"]["point_bias"]))
    doc["hands"]["swap_rate"] = 0.0
    for dotted, value in edit.items():
        *keys, last = dotted.split("__")
        node = doc
        for k in keys:
            node = node[k]
        if value is None:
            del node[last]
        else:
            node[last] = value
    path = tmp_path / name
    path.write_text(json.dumps(doc))
    return path


def test_the_loader_refuses_a_bad_file_naming_the_field(tmp_path):
    assert load_fit(_fit_file(tmp_path)).parts[3].dof == 50.0
    bad = _fit_file(tmp_path, "bad.json", parts__hands__error__dof=-1.0)
    with pytest.raises(SensorError, match=r"bad\.json: parts\.hands\.error: field 'dof'"):
        load_fit(bad)
    gone = _fit_file(tmp_path, "gone.json", parts__face__confidence__std=None)
    with pytest.raises(SensorError, match=r"gone\.json: parts\.face\.confidence: missing field 'std'"):
        load_fit(gone)
    short = _fit_file(tmp_path, "short.json", parts__body__confidence__mean=[0.5])
    with pytest.raises(SensorError, match=r"short\.json: parts\.body\.confidence: field 'mean'"):
        PoseNoiseConfig.from_fit(short)
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(SensorError, match=r"junk\.json: not JSON"):
        load_fit(tmp_path / "junk.json")
    with pytest.raises(SensorError, match=r"absent\.json: cannot read"):
        load_fit(tmp_path / "absent.json")


def test_the_cli_exits_2_with_one_line_on_a_bad_setting(capsys):
    assert main(["--frames", "1", "--pairs", "unused.npz"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--frames" in err[0]


def _body_errors(noise, recording, frames=12, distance=2.5):
    from sim.world import PersonSpec, World, WorldConfig

    world = World(WorldConfig(noise=noise, robot_dynamics=False, lidar=None, max_people=1), seed=3)
    try:
        world.reset([PersonSpec(recording, distance, 0.0)], seed=3)
        mags, hand_conf = [], []
        for _ in range(frames):
            world.step()
            kp = world.pose_estimator.pose_of(0).keypoints
            ob = world.observation(0)
            vis = ob.visible[sk.BODY]
            mags.append(np.linalg.norm(kp[sk.BODY, :2] - ob.uv[sk.BODY], axis=1)[vis])
            hand_conf.append(kp[sk.RIGHT_HAND, 2])
        return np.concatenate(mags), np.array(hand_conf)
    finally:
        world.close()


def _mean_body_offset(noise, recording, frames=8):
    from sim.world import PersonSpec, World, WorldConfig

    with World(WorldConfig(noise=noise, robot_dynamics=False, lidar=None, max_people=1), seed=3) as world:
        world.reset([PersonSpec(recording, 2.5, 0.0)], seed=3)
        dx = []
        for _ in range(frames):
            world.step()
            kp, ob = world.pose_estimator.pose_of(0).keypoints, world.observation(0)
            vis = ob.visible[sk.BODY]
            dx.append((kp[sk.BODY, 0] - ob.uv[sk.BODY, 0])[vis])
        return float(np.mean(np.concatenate(dx)))


def test_the_fitted_rendered_sensor_follows_the_file(tmp_path, standing_recording):
    small, _ = _body_errors(PoseNoiseConfig.from_fit(_fit_file(tmp_path, "s.json", scale=2.0)), standing_recording)
    large, _ = _body_errors(PoseNoiseConfig.from_fit(_fit_file(tmp_path, "l.json", scale=8.0)), standing_recording)
    # Two near-Gaussian axes of scale s: the error magnitude's median is s * sqrt(2 ln 2).
    assert np.median(small) == pytest.approx(2.0 * 1.177, rel=0.25)
    assert np.median(large) == pytest.approx(8.0 * 1.177, rel=0.25)
    _, hand_conf = _body_errors(PoseNoiseConfig.from_fit(_fit_file(tmp_path, "m.json", rate=0.0)),
                                standing_recording, frames=4)
    assert np.all(hand_conf == 0.0)   # never found: zero confidence on every point
    shifted = _fit_file(tmp_path, "b.json", scale=2.0, parts__body__error__point_bias=[[3.0, 0.0]] * 17)
    mean_dx = _mean_body_offset(PoseNoiseConfig.from_fit(shifted), standing_recording)
    assert mean_dx == pytest.approx(6.0, abs=1.0)   # 3 scales of 2 px to the right
    default, _ = _body_errors(PoseNoiseConfig(), standing_recording, frames=4)
    assert PoseNoiseConfig().fit is None and len(default)


def test_the_world_loads_the_shipped_fit_by_default_and_modelled_noise_on_request(tmp_path):
    from sim.sensors import DEFAULT_FIT_PATH
    from sim.world import World, WorldConfig, WorldError

    assert WorldConfig().noise_model == "fitted"
    with pytest.raises(WorldError, match="noise_model"):
        WorldConfig(noise_model="learned")
    assert load_fit(DEFAULT_FIT_PATH).hand_swap_rate >= 0.0   # the shipped file validates
    small = dict(robot_dynamics=False, lidar=None, max_people=1)
    with World(WorldConfig(**small)) as world:
        assert world.pose_estimator.noise.fit.path == str(DEFAULT_FIT_PATH)
        assert world.pose_estimator.noise.occluded_sigma_mult == PoseNoiseConfig().occluded_sigma_mult
    own = PoseNoiseConfig.from_fit(_fit_file(tmp_path, "own.json"))
    with World(WorldConfig(noise=own, **small)) as world:                      # a fit of one's own is kept
        assert world.pose_estimator.noise.fit.path.endswith("own.json")
    with World(WorldConfig(noise=own, noise_model="modelled", **small)) as world:   # modelled: no fit at all
        assert world.pose_estimator.noise.fit is None


def _trial_found_shares(noise, recording, trials=12, frames=15):
    from sim.world import PersonSpec, World, WorldConfig

    shares = []
    with World(WorldConfig(noise=noise, robot_dynamics=False, lidar=None, max_people=1), seed=3) as world:
        for trial in range(trials):
            world.reset([PersonSpec(recording, 2.5, 0.0)], seed=100 + trial)
            conf = []
            for _ in range(frames):
                world.step()
                conf.append(world.pose_estimator.pose_of(0).keypoints[[sk.LEFT_HAND.start, sk.RIGHT_HAND.start], 2])
            shares.append((np.array(conf) > 0).mean(0))
    return np.array(shares)


def test_the_fitted_sensor_loses_some_peoples_hands_for_the_whole_trial(tmp_path, standing_recording):
    def fit_with(name, sigma):
        path = _fit_file(tmp_path, name, parts__hands__detection__person_sigma=sigma,
                         parts__hands__detection__person_shared=1.0)
        doc = json.loads(path.read_text())
        doc["parts"]["hands"]["detection"]["rate"] = [0.5] * len(doc["parts"]["hands"]["detection"]["rate"])
        path.write_text(json.dumps(doc))
        return PoseNoiseConfig.from_fit(path)

    spread = _trial_found_shares(fit_with("spread.json", 4.0), standing_recording)
    same = _trial_found_shares(fit_with("same.json", 0.0), standing_recording)
    assert spread.mean() == pytest.approx(0.5, abs=0.25) and same.mean() == pytest.approx(0.5, abs=0.15)
    assert spread[:, 0].std() > 0.3 > 0.2 > same[:, 0].std()        # people differ; frames of one trial hardly
    assert np.corrcoef(spread.T)[0, 1] > 0.8                          # the two hands share the offset


def test_older_fits_load_without_flickers_or_a_persons_offset_and_bad_ones_name_the_field(tmp_path):
    older = load_fit(_fit_file(tmp_path, "older.json", parts__hands__detection__flicker_share=None,
                               parts__hands__detection__person_sigma=None, parts__hands__detection__person_shared=None))
    hands = older.parts[3]
    assert (hands.flicker_share, hands.person_sigma, hands.person_shared) == (0.0, 0.0, 0.0)
    bad = _fit_file(tmp_path, "bad.json", parts__hands__detection__flicker_share=1.5)
    with pytest.raises(SensorError, match=r"bad\.json: parts\.hands\.detection: field 'flicker_share'"):
        load_fit(bad)
