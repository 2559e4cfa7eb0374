"""SocioGesture/Greeter-v0 and GreeterParams-v0: gymnasium contract, reward, determinism, fast mode."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from scenarios.env import ENV_IDS
from scenarios.env.greeter_env import action_from_params, params_from_action
from scenarios.env.observation import BEHAVIORS
from scenarios.env.replay import TraceReplay
from scenarios.env.reward import RewardConfig
from scenarios.env.session import AgentPolicy, Session
from scenarios.env.traces import TraceBuilder, TraceError, TraceSet, synthetic_traces
from scenarios.trial import TrialConfig
from sg.control.safety import approach_stop_distance
from sg.core.types import ALL_CLASSES, APPROACHING_BEHAVIORS, Behavior, Command, Frame
from sg.hardware.g1 import G1Robot, G1RobotConfig
from sim.robot import SimLink

GREETER = "scenarios.env:SocioGesture/Greeter-v0"
PARAMS = "scenarios.env:SocioGesture/GreeterParams-v0"


@pytest.fixture(scope="module")
def trace_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("traces") / "synthetic.npz"
    synthetic_traces(ALL_CLASSES, participants=2, seed=3).save(path)
    return path


def _stop_trial(traces: TraceSet) -> int:
    return int(np.flatnonzero(traces.trials["gesture"] == "stop")[0])


@pytest.mark.parametrize("env_id", [GREETER, PARAMS])
def test_check_env_passes_without_warnings(env_id, trace_path):
    env = gym.make(env_id, traces=trace_path, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    env.close()


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec_runs(mode, trace_path):
    venv = gym.make_vec(GREETER, num_envs=2, vectorization_mode=mode, traces=str(trace_path))
    try:
        obs, info = venv.reset(seed=5)
        assert obs["fused"].shape == (2, len(ALL_CLASSES))
        rng = np.random.default_rng(0)
        ended = 0
        for _ in range(60):
            obs, reward, terminated, truncated, info = venv.step(rng.integers(0, len(BEHAVIORS), size=2))
            assert reward.shape == (2,) and np.all(np.isfinite(reward))
            ended += int(terminated.sum())
        assert ended > 0, "random behaviours should end some trials within 60 steps"
    finally:
        venv.close()


def test_reward_punishes_approach_on_stop_and_rewards_halt(trace_path):
    env = gym.make(GREETER, traces=trace_path).unwrapped
    stop = _stop_trial(env.backend.traces)
    wait_steps = 5   # past the idle lead-in, into the stroke
    results = {}
    for behavior in BEHAVIORS:
        env.reset(seed=0, options={"trials": [stop]})
        for _ in range(wait_steps):
            env.step(BEHAVIORS.index(Behavior.NONE))
        total, terminated, info = 0.0, False, {}
        _, reward, terminated, _, info = env.step(BEHAVIORS.index(behavior))
        total += reward
        while not terminated:
            _, reward, terminated, _, info = env.step(BEHAVIORS.index(Behavior.NONE))
            total += reward
        results[behavior] = (total, info)
    for behavior in APPROACHING_BEHAVIORS:
        total, info = results[behavior]
        assert total <= RewardConfig().stop_approach, behavior
        assert info["record"]["stop_approach"] is True
    assert results[Behavior.HALT][0] == RewardConfig().correct
    assert results[Behavior.WAVE_BACK][0] == RewardConfig().wrong
    assert results[Behavior.NONE][0] == RewardConfig().no_action
    assert max(r for r, _ in results.values()) == results[Behavior.HALT][0]


def _ramp_traces(end_distance: float, box=(300, 100, 340, 400)) -> TraceSet:
    """One 'come' trial whose person walks from 2.2 m to ``end_distance``, seen in ``box``."""
    k = len(ALL_CLASSES)
    builder = TraceBuilder(ALL_CLASSES, 30.0, "ramp",
                           meta={"window": 16, "stride": 8, "hfov_rad": G1RobotConfig().camera.hfov_rad})
    builder.begin_trial(gesture="come", participant="P", take=0, facing=0.0, distance0=2.2,
                        stroke=(0.5, 1.5), onset=0.4, end=1.8, duration=5.0)
    probs = np.full(k, 0.02, np.float32)
    probs[ALL_CLASSES.index("come")] = 1 - 0.02 * (k - 1)
    for i in range(150):
        d = 2.2 + (end_distance - 2.2) * min(i / 120, 1.0)
        builder.add_frame(t=i / 30, visible=True, has_pred=i >= 15, fused=probs, body=probs, hand=probs,
                          u=0.1, u_terms=(0.1, 0.0, 0.1), pred_t=(15 + 8 * ((i - 15) // 8)) / 30 if i >= 15 else math.nan,
                          confident=ALL_CLASSES.index("come") if i >= 15 else -1, face_present=True,
                          face_score=0.9, distance=d, true_distance=d, xyxy=box, last_seen=i / 30,
                          track_id=1,
                          in_stroke=15 <= i <= 45)
    return builder.build()


def test_reward_punishes_coming_closer_than_social_distance():
    session = Session(TraceReplay(_ramp_traces(0.8)), RewardConfig(), TrialConfig())
    session.begin(0, np.random.default_rng(0), AgentPolicy())
    total = 0.0
    while not session.trial.ended:
        total += session.tick()
    assert "too_close" in session.trial.violations
    assert total == RewardConfig().too_close
    assert session.record().closer_than_social


class _ApproachAt:
    """Approaches the focused person once, at ``t``, asking to stop at ``stop_at``."""

    def __init__(self, t: float, stop_at: float):
        self.t, self.stop_at, self.done = t, stop_at, False

    def reset(self):
        self.done = False

    def decide(self, obs, now):
        p = obs.target_person
        if self.done or now < self.t or p is None:
            return None
        self.done = True
        return Command(Behavior.APPROACH, now, p.track_id, p.distance, stop_at=self.stop_at)


@pytest.mark.parametrize("box", [(300, 100, 340, 400), (100, 100, 140, 400)], ids=["ahead", "to the left"])
def test_approach_stops_at_the_commanded_distance_and_never_closer(box):
    session = Session(TraceReplay(_ramp_traces(2.2, box)), RewardConfig(), TrialConfig())
    session.begin(0, np.random.default_rng(0), _ApproachAt(20 / 30, stop_at=0.5))  # the robot keeps 1.0 m
    total = 0.0
    while not session.trial.ended:
        total += session.tick()
    record = session.record()
    assert record.first_action == "approach" and record.success
    # Within the G1 backend's arrival tolerance, plus the little travel budget a turning path uses up.
    tolerance = G1RobotConfig().arrive_tolerance_m + 0.01
    assert approach_stop_distance(1.0) - 0.01 <= record.min_distance_m <= approach_stop_distance(1.0) + tolerance
    assert total == RewardConfig().correct


class _Odometry:
    """Pairs each pass's perceived distance with the robot's odometry at that pass."""

    def __init__(self, link):
        self.link, self.rows = link, []

    def on_step(self, step):
        x, y, _, _ = self.link.odometry()
        self.rows.append((step.output.people[0].distance, math.hypot(x, y)))


def test_fast_mode_runs_the_g1_backend_and_perception_follows_its_odometry():
    replay = TraceReplay(_ramp_traces(2.2))
    assert isinstance(replay.robot, G1Robot) and isinstance(replay.robot.link, SimLink)
    odometry = _Odometry(replay.link)
    agent = AgentPolicy()
    session = Session(replay, RewardConfig(), TrialConfig())
    session.begin(0, np.random.default_rng(0), agent, observers=[odometry])
    for _ in range(20):
        session.tick()
    agent.choose(Behavior.APPROACH)
    for _ in range(45):
        session.tick()
    assert session.robot_state().moving and session.robot_state().busy
    travelled = [d for _, d in odometry.rows]
    assert travelled[-1] > 0.2 and all(b >= a for a, b in zip(travelled, travelled[1:]))
    for perceived, d in odometry.rows:
        assert perceived == pytest.approx(2.2 - d, abs=1e-5)  # the recorded 2.2 m, seen from where the robot is
    agent.choose(Behavior.HALT)
    session.tick()
    state = session.robot_state()
    assert not state.moving and not state.busy and state.behavior is Behavior.HALT
    for _ in range(10):
        session.tick()
    assert replay.link.speed == 0.0   # the base braked to a stand


def test_a_held_replay_keeps_classifying_at_the_recognizer_stride():
    replay = TraceReplay(_ramp_traces(2.2))
    replay.begin(0, np.random.default_rng(0))
    fresh = [bool(replay.step(Frame(np.zeros((2, 2, 3), np.uint8), i / 30, i)).predictions) for i in range(150, 190)]
    assert sum(fresh) == 5 and all(not a or not b for a, b in zip(fresh, fresh[1:]))
    last = replay.step(Frame(np.zeros((2, 2, 3), np.uint8), 190 / 30, 190)).people[0]
    assert last.last_seen == pytest.approx(149 / 30 + 41 / 30)   # still tracked


@pytest.mark.parametrize("env_id,action_of", [
    (GREETER, lambda env, rng: int(rng.integers(len(BEHAVIORS)))),
    (PARAMS, lambda env, rng: rng.uniform(0, 1, env.action_space.shape).astype(np.float32)),
])
def test_same_seed_same_episode(env_id, action_of, trace_path):
    def rollout(seed):
        env = gym.make(env_id, traces=trace_path, trials_per_episode=3).unwrapped
        rng = np.random.default_rng(11)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for _ in range(40):
            obs, reward, terminated, _, info = env.step(action_of(env, rng))
            out.append((obs, reward, info))
            if terminated:
                break
        env.close()
        return out

    a, b, c = rollout(7), rollout(7), rollout(8)
    assert gym.utils.env_checker.data_equivalence(a, b, exact=True)
    assert not gym.utils.env_checker.data_equivalence(a, c, exact=True)


def test_params_env_scores_the_paper_policy_like_its_metrics(trace_path):
    from sg.control.conservative import ConservativeParams

    env = gym.make(PARAMS, traces=trace_path).unwrapped
    classes = env.classes
    paper = action_from_params(ConservativeParams(), (0.6, 0.4), classes)
    params, face = params_from_action(paper, classes)
    assert params == ConservativeParams() and face == (0.6, 0.4)
    env.reset(seed=0, options={"trials": "all"})
    _, reward_paper, terminated, _, info = env.step(paper)
    assert terminated and info["trials"] == env.backend.num_trials
    never = paper.copy()
    never[-len(classes):] = 1.0   # thresholds no prediction reaches: the robot never acts
    env.reset(seed=0, options={"trials": "all"})
    _, reward_never, _, _, info_never = env.step(never)
    assert info_never["summary"]["acted"] == 0 and info_never["success_rate"] == 0.0
    assert reward_never == pytest.approx(RewardConfig().no_action)
    assert info["summary"]["acted"] > 0


def test_face_hysteresis_replay_matches_the_recording_at_paper_thresholds():
    traces = synthetic_traces(ALL_CLASSES, gestures=("idle",), participants=1)
    replay = TraceReplay(traces)
    replay.set_face_hysteresis(0.6000001, 0.4)   # forces recomputation from the recorded EMA
    replay.begin(0, np.random.default_rng(0))
    assert np.array_equal(replay._face, traces.trial_frames(0)["face_present"])
    replay.set_face_hysteresis(0.99, 0.98)
    replay.begin(0, np.random.default_rng(0))
    assert not replay._face.any()


def test_render_fast_mode_panel(trace_path):
    env = gym.make(GREETER, traces=trace_path, render_mode="rgb_array")
    env.reset(seed=1)
    env.step(0)
    image = env.render()
    assert image.shape == (480, 640, 3) and image.dtype == np.uint8 and image.std() > 0
    env.close()
    env.close()


def test_bad_trace_files_name_the_file_and_field(tmp_path):
    with pytest.raises(TraceError, match="no such trace file"):
        TraceSet.load(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(TraceError, match="junk.npz"):
        TraceSet.load(tmp_path / "junk.npz")
    traces = synthetic_traces(ALL_CLASSES, gestures=("wave",), participants=1)
    bad = dict(traces.frames)
    bad["fused"] = bad["fused"] * 3.0
    TraceSet(traces.classes, traces.fps, traces.pool, bad, traces.trials, traces.image_size,
             traces.meta).save(tmp_path / "bad.npz")
    with pytest.raises(TraceError, match=r"bad.npz: field 'frame_fused'"):
        TraceSet.load(tmp_path / "bad.npz")
    with pytest.raises(TraceError, match=r"field 'meta.hfov_rad'"):
        TraceSet(traces.classes, traces.fps, traces.pool, traces.frames, traces.trials, traces.image_size,
                 {"window": 16, "stride": 8}).save(tmp_path / "no_fov.npz")
        TraceSet.load(tmp_path / "no_fov.npz")
    with pytest.raises(TraceError, match="missing.npz: no such trace file"):
        gym.make(GREETER, traces=tmp_path / "missing.npz")


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_gym_make_works_for_every_registered_id_with_no_arguments(env_id):
    """Plain ``gym.make(id)``: fast mode on the shipped traces, check_env clean, an episode runs."""
    import scenarios  # noqa: F401  (importing the package registers the ids)

    env = gym.make(env_id)
    try:
        assert env.unwrapped.mode == "fast" and env.unwrapped.backend.traces.pool == "lab"
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            check_env(env.unwrapped)
            obs, info = env.reset(seed=0)   # through the wrappers gym.make adds (passive checker, order enforcing)
            assert env.observation_space.contains(obs)
            terminated = False
            for _ in range(500):
                obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
                assert np.isfinite(reward)
                if terminated or truncated:
                    break
            assert terminated
    finally:
        env.close()


def test_the_shipped_traces_are_a_small_real_recording():
    from sg.core.assets import DEFAULT_TRACES

    path = Path(DEFAULT_TRACES)
    assert path.is_file() and path.stat().st_size < 1_000_000
    assert path.parent.name == "traces" and path.parent.parent.name == "assets"
    traces = TraceSet.load(path)
    assert traces.meta["generator"] == "scenarios.env.traces"          # recorded in the MuJoCo world, not synthetic
    assert traces.meta["sensing"] == "rendered" and traces.pool == "lab"
    assert set(traces.trials["participant"].tolist()) == {"lab01"}
    assert sorted(traces.trials["gesture"].tolist()) == sorted(ALL_CLASSES)   # one take per gesture
    assert not Path(traces.meta["config"]["checkpoint"]).is_absolute()         # no machine's path inside
    assert "--out assets/traces/lab01.npz" in (path.parent / "README.md").read_text()


def test_reward_config_keeps_safety_dominant():
    with pytest.raises(ValueError, match="stop_approach"):
        RewardConfig(stop_approach=0.0)


# --- full mode: the MuJoCo world and the perception stack ------------------------------------------


def _come_after(t0: float):
    """Scripted recognizer output: 'come' at p=0.9 after t0, 'scratch_head' at p=0.5 before."""
    return lambda t_end, track_id: ("come", 0.9) if t_end > t0 else ("scratch_head", 0.5)


def test_full_mode_check_env_and_camera_render(scripted):
    from scenarios.env.live import FullModeConfig

    env = gym.make(GREETER, mode="full", full=FullModeConfig(participants=1, gestures=("wave",)),
                   recognizer=scripted(_come_after(1.5)), render_mode="rgb_array")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            check_env(env.unwrapped)
        env.reset(seed=0)
        obs, *_ = env.step(0)
        assert obs["person"][0] == 1.0 and 1.5 < obs["person"][5] < 3.0   # the participant, 2.0-2.5 m away
        image = env.render()
        assert image.shape == (480, 640, 3) and image.dtype == np.uint8
    finally:
        env.close()
        env.close()


@pytest.mark.slow
def test_fast_mode_replays_full_mode_trials_faithfully(scripted, tmp_path):
    """Record traces in full mode, then run the paper's policy in both modes: the same trials."""
    from sg.control.conservative import ConservativeParams
    from scenarios.env.live import FullModeConfig
    from scenarios.env.traces import record_traces

    config = FullModeConfig(participants=1, gestures=("come", "stop"))
    record_traces(config, recognizer=scripted(_come_after(1.5)), progress=False).save(tmp_path / "t.npz")
    outcomes = {}
    for mode, kwargs in (("fast", dict(traces=tmp_path / "t.npz")),
                         ("full", dict(full=config, recognizer=scripted(_come_after(1.5))))):
        env = gym.make(PARAMS, mode=mode, **kwargs).unwrapped
        env.reset(seed=0, options={"trials": "all"})
        _, reward, _, _, info = env.step(env.action_from_params(ConservativeParams()))
        env.close()
        outcomes[mode] = (reward, info["records"])
    (r_fast, fast), (r_full, full) = outcomes["fast"], outcomes["full"]
    assert r_fast == r_full
    for a, b in zip(fast, full):
        for key in ("gesture", "first_action", "success", "stop_approach", "recognized"):
            assert a[key] == b[key], key
        assert a["time_to_action_s"] == pytest.approx(b["time_to_action_s"], abs=1e-6)
        assert a["min_distance_m"] >= 1.0 and b["min_distance_m"] >= 1.0
    come = next(r for r in fast if r["gesture"] == "come")
    assert come["first_action"] == "approach" and come["success"] and come["min_distance_m"] >= 1.0


def test_traces_of_a_recording_folder_play_its_files_and_name_its_pool(scripted, tmp_path):
    """`scenarios.env.traces --recordings`: one trial per file, as scenarios.greeter plays them."""
    from scenarios.env.live import FullModeConfig
    from scenarios.env.traces import record_traces, recorded_pool
    from sim.motion.__main__ import main as motion

    folder = tmp_path / "rec"
    assert motion(["build", "--pool", "adapt", "--participants", "1", "--gestures", "stop", "--takes", "1",
                   "--hands", "forearm", "--out", str(folder), "--no-progress"]) == 0
    config = FullModeConfig(gestures=("stop", "wave"), recordings=str(folder))
    traces = record_traces(config, recognizer=scripted(_come_after(1.5)), progress=False)
    assert traces.pool == "adapt" and traces.num_trials == 1      # the manifest's pool: tune refuses a live one
    assert list(traces.trials["gesture"]) == ["stop"] and list(traces.trials["participant"]) == ["adapt01"]
    assert traces.meta["config"]["recordings"] == str(folder)
    (folder / "manifest.json").unlink()
    assert recorded_pool(config) == "recordings"
    with pytest.raises(ValueError, match="no recording of the selected gestures"):
        record_traces(FullModeConfig(gestures=("come",), recordings=str(folder)), recognizer=scripted(_come_after(1.5)),
                      progress=False)
