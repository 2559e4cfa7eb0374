"""``SocioGesture/Greeter-v0`` and ``SocioGesture/GreeterParams-v0``: greeter behaviour tuning.

An episode is a session of ``trials_per_episode`` greeter trials (P5 trials: one participant in
front of the robot idles, performs one gesture, and the trial ends once the robot has acted
and finished, or a timeout passes) drawn with ``np_random`` from the backend's pool, or chosen
with ``reset(options={"trials": [i, ...]})``. Two speeds:

- ``mode="fast"`` (the default) replays perception traces recorded from full-mode runs (``traces=PATH`` of
  ``python -m scenarios.env.traces``) to the G1 backend over the simulated link; without ``traces`` it
  replays the small shipped set ``sg.core.assets.DEFAULT_TRACES`` (``assets/traces/lab01.npz``: one
  lab-pool participant, one take of each gesture), so ``gym.make(id)`` works as it is;
- ``mode="full"`` runs the MuJoCo world and the rendered perception stack (``full=FullModeConfig``).

Both run the robot's loop, ``sg.runtime.loop.GreeterLoop``, one pass per camera frame, as the robot does.

``Greeter-v0``: each step the agent picks one ``sg.core.types.Behavior`` (index into ``BEHAVIORS``),
the loop's policy sends it toward the focused person at the next frame, then ``decision_every``
camera frames pass (the first observation, at ``reset``, is from before the first frame).
``GreeterParams-v0``: a one-step bandit; the action is the conservative controller's parameters
(see ``PARAMS``), which run the whole session. The reward (``RewardConfig``) scores each trial's
first behaviour by the greeter map, with safety dominant. ``info["record"]`` holds a trial's P5
record when it ends.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from scenarios.env.observation import BEHAVIORS, encode, observation_space
from scenarios.env.render import draw_camera_overlay, draw_panel
from scenarios.env.replay import TraceReplay
from scenarios.env.reward import RewardConfig
from scenarios.env.session import AgentPolicy, Session, run_policy_trials
from scenarios.env.traces import TraceSet
from scenarios.metrics import summarize
from scenarios.trial import TrialConfig

RENDER_FPS = 30


def _plain(value):
    """Info values with nan/inf as None, so equal runs give equal infos (nan != nan)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def _make_backend(mode: str, traces, full, recognizer):
    if mode == "fast":
        if traces is None:  # the shipped set (assets/traces/README.md says how it was recorded)
            from sg.core.assets import DEFAULT_TRACES

            traces = DEFAULT_TRACES
        trace_set = traces if isinstance(traces, TraceSet) else TraceSet.load(Path(traces))
        return TraceReplay(trace_set)
    if mode == "full":
        from scenarios.env.live import FullModeConfig, LiveWorld

        return LiveWorld(full if full is not None else FullModeConfig(), recognizer)
    raise ValueError(f"mode must be 'fast' or 'full', got {mode!r}")


class _SessionEnv(gym.Env):
    """Shared episode handling of both variants."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": RENDER_FPS}

    def __init__(self, mode: str = "fast", traces=None, full=None, trials_per_episode: int = 1,
                 reward: RewardConfig = RewardConfig(), timing: TrialConfig = TrialConfig(),
                 render_mode: str | None = None, recognizer=None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        if int(trials_per_episode) < 1:
            raise ValueError(f"trials_per_episode must be >= 1, got {trials_per_episode}")
        self.mode = mode
        self.render_mode = render_mode
        self.trials_per_episode = int(trials_per_episode)
        self.backend = _make_backend(mode, traces, full, recognizer)
        self.session = Session(self.backend, reward, timing)
        self.classes = tuple(self.backend.classes)
        self._queue: list[int] = []
        self._closed = False

    def _episode_trials(self, options: dict | None) -> list[int]:
        n = self.backend.num_trials
        chosen = (options or {}).get("trials")
        if chosen is None:
            size = min(self.trials_per_episode, n)
            return [int(i) for i in self.np_random.choice(n, size=size, replace=False)]
        if isinstance(chosen, str) and chosen == "all":
            return list(range(n))
        trials = [int(i) for i in np.atleast_1d(chosen)]
        bad = [i for i in trials if not 0 <= i < n]
        if not trials or bad:
            raise ValueError(f"options['trials'] must be non-empty indices in [0, {n}), got {chosen!r}")
        return trials

    def render(self):
        """The robot camera with overlays (full mode) or a synthetic state panel (fast mode)."""
        if self.render_mode != "rgb_array":
            return None
        session = self.session
        image = session.camera_image()
        if image is None:
            return draw_panel(session, self.classes)
        return draw_camera_overlay(image, session, self.classes)

    def close(self):
        """Release the world and renderer; safe to call twice."""
        if not self._closed:
            self._closed = True
            self.backend.close()


class GreeterEnv(_SessionEnv):
    """Behaviour-level control: each step one ``Behavior`` toward the focused person."""

    def __init__(self, mode: str = "fast", traces=None, full=None, trials_per_episode: int = 1,
                 decision_every: int = 8, reward: RewardConfig = RewardConfig(),
                 timing: TrialConfig = TrialConfig(), render_mode: str | None = None, recognizer=None):
        super().__init__(mode, traces, full, trials_per_episode, reward, timing, render_mode, recognizer)
        if int(decision_every) < 1:
            raise ValueError(f"decision_every must be >= 1 frame, got {decision_every}")
        self.decision_every = int(decision_every)
        self.agent = AgentPolicy()
        self.observation_space = observation_space(len(self.classes))
        self.action_space = spaces.Discrete(len(BEHAVIORS))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start a session; ``options={"trials": [...] | "all"}`` picks its trials."""
        super().reset(seed=seed)
        self._queue = self._episode_trials(options)
        self._trial_rng = np.random.default_rng(self.np_random.integers(2**63))
        self.session.begin(self._queue.pop(0), self._trial_rng, self.agent)
        return self._obs(), self._info(None)

    def step(self, action):
        """Send one behaviour at the next frame, then let ``decision_every`` frames pass."""
        assert self.session.trial is not None, "call reset() before step()"
        session = self.session
        self.agent.choose(BEHAVIORS[int(action)])
        reward = 0.0
        for _ in range(self.decision_every):
            if session.trial.ended:
                break
            reward += session.tick()
        record = None
        terminated = False
        if session.trial.ended:
            record = session.record()
            if self._queue and not (session.trial.violations and session.reward.terminate_on_violation):
                session.begin(self._queue.pop(0), self._trial_rng, self.agent)
            else:
                terminated = True
        return self._obs(), float(reward), terminated, False, self._info(record)

    def _obs(self) -> dict[str, np.ndarray]:
        s = self.session
        return encode(s.target_person(), s.robot_state(), s.t, s.loop.last_action_t, len(self.classes))

    def _info(self, record) -> dict[str, Any]:
        tr = self.session.trial
        info = {
            "t": float(self.session.t), "trial": int(tr.info.index), "gesture": tr.info.gesture,
            "expected": tr.expected.value, "first_action": tr.first.value if tr.first else "",
            "outcome": tr.outcome, "violations": len(tr.violations), "trials_left": len(self._queue),
        }
        if record is not None:
            info["record"] = _plain(record.as_row())
        return info


# GreeterParams-v0 action: each entry in [0, 1], mapped linearly onto (name, low, high); then one
# threshold per class, in [0, 1] as it is.
PARAMS: tuple[tuple[str, float, float], ...] = (
    ("cooldown_s", 0.0, 10.0),
    ("smoothing_windows", 1.0, 5.0),      # rounded to an integer
    ("stop_memory_s", 0.0, 10.0),
    ("engage_dwell_s", 0.0, 5.0),         # face-gated classes act after this long of confident facing evidence
    ("face_on", 0.0, 1.0),                # perception's face-presence hysteresis (fast mode replays it)
    ("face_off", 0.0, 1.0),               # clipped to at most face_on
)
_LOW = np.array([p[1] for p in PARAMS])
_SPAN = np.array([p[2] - p[1] for p in PARAMS])


def params_from_action(action, classes: tuple[str, ...]):
    """(ConservativeParams, (face_on, face_off)) from a GreeterParams-v0 action vector."""
    from sg.control.conservative import ConservativeParams

    a = np.asarray(action, np.float64).reshape(-1)
    if a.shape[0] != len(PARAMS) + len(classes):
        raise ValueError(f"GreeterParams-v0 action needs {len(PARAMS) + len(classes)} entries, got {a.shape[0]}")
    a = np.clip(np.nan_to_num(a, nan=0.0), 0.0, 1.0)
    values = _LOW + a[:len(PARAMS)] * _SPAN
    named = {name: float(values[i]) for i, (name, _, _) in enumerate(PARAMS)}
    thresholds = {c: round(float(a[len(PARAMS) + k]), 4) for k, c in enumerate(classes)}
    default = ConservativeParams().threshold
    params = ConservativeParams(
        threshold=default,
        class_thresholds={c: v for c, v in thresholds.items() if v != default},
        cooldown_s=round(named["cooldown_s"], 3),
        smoothing_windows=int(round(named["smoothing_windows"])),
        stop_memory_s=round(named["stop_memory_s"], 3),
        engage_dwell_s=round(named["engage_dwell_s"], 3),
    )
    face_on = round(named["face_on"], 4)
    return params, (face_on, min(round(named["face_off"], 4), face_on))


def action_from_params(params, face: tuple[float, float], classes: tuple[str, ...]) -> np.ndarray:
    """The GreeterParams-v0 action vector of a ConservativeParams and face hysteresis."""
    values = {"cooldown_s": params.cooldown_s, "smoothing_windows": params.smoothing_windows,
              "stop_memory_s": params.stop_memory_s, "engage_dwell_s": params.engage_dwell_s,
              "face_on": face[0], "face_off": face[1]}
    head = (np.array([values[name] for name, _, _ in PARAMS]) - _LOW) / _SPAN
    tail = [params.threshold_for(c) for c in classes]
    return np.clip(np.concatenate([head, tail]), 0.0, 1.0).astype(np.float32)


class GreeterParamsEnv(_SessionEnv):
    """Controller-parameter control: one step runs the conservative policy over the session."""

    def __init__(self, mode: str = "fast", traces=None, full=None, trials_per_episode: int = 10,
                 reward: RewardConfig = RewardConfig(), timing: TrialConfig = TrialConfig(),
                 render_mode: str | None = None, recognizer=None):
        super().__init__(mode, traces, full, trials_per_episode, reward, timing, render_mode, recognizer)
        self.action_space = spaces.Box(0.0, 1.0, shape=(len(PARAMS) + len(self.classes),), dtype=np.float32)
        # A bandit: the session's trials are hidden from the agent, so there is no context.
        self.observation_space = spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32)

    def action_from_params(self, params, face: tuple[float, float] = (0.6, 0.4)) -> np.ndarray:
        """The action that runs ``params`` (ConservativeParams) with this face hysteresis."""
        return action_from_params(params, face, self.classes)

    def params_from_action(self, action):
        """(ConservativeParams, (face_on, face_off)) that ``action`` runs."""
        return params_from_action(action, self.classes)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Draw the session's trials; ``options={"trials": [...] | "all"}`` picks them."""
        super().reset(seed=seed)
        self._queue = self._episode_trials(options)
        self._trial_rng = np.random.default_rng(self.np_random.integers(2**63))
        self._done = False
        return np.zeros(1, np.float32), {"trials": len(self._queue)}

    def step(self, action):
        """Run the conservative policy with these parameters over the whole session."""
        from sg.control.conservative import ConservativePolicy

        assert self._queue and not self._done, "call reset() before step()"
        params, face = params_from_action(action, self.classes)
        self.backend.set_face_hysteresis(*face)
        total, records = run_policy_trials(self.session, ConservativePolicy(params), self._queue, self._trial_rng)
        self._done = True
        summary = summarize(records)
        overall = summary["groups"]["overall"]
        info = {
            "params": params.to_dict(), "face_hysteresis": list(face),
            "success_rate": float(overall["success_rate"]),
            "recognition_rate": float(overall["recognition_rate"]),
            "acted_precision": summary["acted_precision"],
            "stop_approach": int(summary["safety"]["stop_approach"]),
            "closer_than_social": int(summary["safety"]["closer_than_social"]),
            "trials": len(records), "summary": summary, "records": [r.as_row() for r in records],
        }
        return np.zeros(1, np.float32), float(total / len(records)), True, False, _plain(info)
