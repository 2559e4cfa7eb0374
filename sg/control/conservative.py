"""The paper's conservative greeter policy: act on confident gestures only, and let stop always win.

Rules (paper §3.2, Table 7; docs/protocols.md, "Controller rules"):
- act only when the fused max probability reaches the class threshold (0.7 by default);
- at most one action per cooldown (5 s), except HALT, which is never delayed;
- an approach never ends closer than 1.0 m, and never starts while stop is in force;
- (beyond the paper) stop is in force for ``stop_memory_s`` after any reading that gave stop at least
  ``stop_veto`` (0.25), confident or not: a stop the recognizer only half sees still keeps the robot
  where it is (a person recorded without fingers raises a hand that it reads as stop 0.3-0.5 in the
  onset, then as thumbs up at 0.85, which would walk up to them); only a confident stop HALTs;
- idle and scratch_head engage only a person whose face is present, and (beyond the paper) only
  after ``engage_dwell_s`` (3.5 s) of continuous facing non-interaction (from the first confident
  reading; no reading since was a confident other class or a faint stop, the last one is a
  confident face-gated class, and none came more than ``dwell_gap_s`` after the one before): a person who
  idles before gesturing (every live trial starts with a lead-in of up to 3 s, as people wait for
  their cue) is not walked up to before the gesture comes. ``policies/params/paper.json`` keeps
  the paper's rule (no dwell);
- the uncertainty score u is never read.
Beyond the paper, as safety backstops that only ever HALT: base motion stops when a person is
measured inside ``proximity_halt_m`` or when the approached person leaves the view. And a
confident unavailability cue (phone call, occupied) from the person being approached turns the
approach into WAIT at once: "unavailability cues cause the robot to wait or maintain distance".
"""

from __future__ import annotations

import json
import math
import os
from collections import deque
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from sg.control.observation import GreeterObservation, PersonState
from sg.control.safety import SOCIAL_DISTANCE_M
from sg.core.io import atomic_write_text
from sg.core.types import APPROACHING_BEHAVIORS, BEHAVIOR_MAP, Behavior, Command

PARAMS_FORMAT = "sg-conservative-params/1"
STOP = "stop"
_FACE_GATED_DEFAULT = tuple(c for c, (_, needs_face) in BEHAVIOR_MAP.items() if needs_face)


class ConservativeParamsError(ValueError):
    """A parameter file or value that the conservative policy cannot use."""


@dataclass(frozen=True)
class ConservativeParams:
    """Tunable parameters of the conservative policy; defaults are the paper's (Table 7)."""

    threshold: float = 0.7                      # fused max probability needed to act
    class_thresholds: dict[str, float] = field(default_factory=dict)  # per-class overrides of threshold
    cooldown_s: float = 5.0                     # minimum time between actions (HALT excepted)
    approach_stop_distance_m: float = 1.0       # approaches end this far from the person (>= 1.0)
    face_gated_classes: tuple[str, ...] = _FACE_GATED_DEFAULT  # act on these only when the face is present
    smoothing_windows: int = 1                  # mean of the last n predictions per track; 1 = off (paper)
    engage_dwell_s: float = 3.5                 # face-gated classes act after this long of continuous confident, facing evidence; 0 = paper
    dwell_gap_s: float = 1.5                    # readings further apart than this (about 6 strides) are not continuous: the dwell restarts
    stop_memory_s: float = 3.0                  # no approach starts this long after any confident stop
    stop_veto: float = 0.25                     # ... or after any reading that gave stop at least this probability; 1 = confident stops only
    visible_within_s: float = 0.5               # a person counts as in view if seen this recently
    proximity_halt_m: float = 0.9               # HALT base motion if anyone is measured closer than this
    halt_on_target_lost: bool = True            # HALT an approach whose person left the view
    act_while_busy: bool = False                # start a new behaviour while one is running (HALT always may)
    wait_interrupts_approach: bool = True       # the approached person's confident phone call / occupied stops the approach

    def __post_init__(self) -> None:
        object.__setattr__(self, "class_thresholds", dict(self.class_thresholds))
        object.__setattr__(self, "face_gated_classes", tuple(self.face_gated_classes))
        _check_probability("threshold", self.threshold)
        for name, value in self.class_thresholds.items():
            if name not in BEHAVIOR_MAP:
                raise ConservativeParamsError(f"class_thresholds: unknown class {name!r}; known: {sorted(BEHAVIOR_MAP)}")
            _check_probability(f"class_thresholds[{name!r}]", value)
        for name in self.face_gated_classes:
            if not isinstance(name, str) or name not in BEHAVIOR_MAP:
                raise ConservativeParamsError(f"face_gated_classes: unknown class {name!r}; known: {sorted(BEHAVIOR_MAP)}")
        if STOP in self.face_gated_classes:
            raise ConservativeParamsError("face_gated_classes: 'stop' must never wait for face presence")
        _check_number("cooldown_s", self.cooldown_s, low=0.0)
        _check_number("approach_stop_distance_m", self.approach_stop_distance_m, low=SOCIAL_DISTANCE_M)
        _check_number("stop_memory_s", self.stop_memory_s, low=0.0)
        _check_probability("stop_veto", self.stop_veto)
        _check_number("engage_dwell_s", self.engage_dwell_s, low=0.0)
        _check_number("dwell_gap_s", self.dwell_gap_s, low=0.0)
        _check_number("visible_within_s", self.visible_within_s, low=0.0)
        _check_number("proximity_halt_m", self.proximity_halt_m, low=0.0)
        if self.proximity_halt_m > self.approach_stop_distance_m:
            raise ConservativeParamsError(
                f"proximity_halt_m: {self.proximity_halt_m} must not exceed approach_stop_distance_m "
                f"{self.approach_stop_distance_m}, or every approach would halt itself"
            )
        if isinstance(self.smoothing_windows, bool) or not isinstance(self.smoothing_windows, int) or self.smoothing_windows < 1:
            raise ConservativeParamsError(f"smoothing_windows: expected an integer >= 1, got {self.smoothing_windows!r}")
        for name in ("halt_on_target_lost", "act_while_busy", "wait_interrupts_approach"):
            if not isinstance(getattr(self, name), bool):
                raise ConservativeParamsError(f"{name}: expected true or false, got {getattr(self, name)!r}")

    def threshold_for(self, label: str) -> float:
        """The confidence a prediction of ``label`` needs before the robot acts on it."""
        return float(self.class_thresholds.get(label, self.threshold))

    def to_dict(self) -> dict:
        """JSON-ready dictionary (with the format tag)."""
        d = asdict(self)
        d["face_gated_classes"] = list(self.face_gated_classes)
        return {"format": PARAMS_FORMAT, **d}

    @classmethod
    def from_dict(cls, data: dict, source: str = "<dict>") -> "ConservativeParams":
        """Build from a dictionary, naming ``source`` and the field in every error."""
        if not isinstance(data, dict):
            raise ConservativeParamsError(f"{source}: expected a JSON object, got {type(data).__name__}")
        data = dict(data)
        fmt = data.pop("format", PARAMS_FORMAT)
        if fmt != PARAMS_FORMAT:
            raise ConservativeParamsError(f"{source}: field 'format' is {fmt!r}, expected {PARAMS_FORMAT!r}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConservativeParamsError(f"{source}: unknown field(s) {unknown}; known: {sorted(known)}")
        if "class_thresholds" in data and not isinstance(data["class_thresholds"], dict):
            raise ConservativeParamsError(f"{source}: field 'class_thresholds' must be an object of class -> threshold")
        if "face_gated_classes" in data and not isinstance(data["face_gated_classes"], (list, tuple)):
            raise ConservativeParamsError(f"{source}: field 'face_gated_classes' must be a list of class names")
        try:
            return cls(**data)
        except ConservativeParamsError as e:
            raise ConservativeParamsError(f"{source}: {e}") from None

    def save(self, path: str | os.PathLike) -> None:
        """Write as JSON, atomically (temp file in the same folder, then rename)."""
        atomic_write_text(path, json.dumps(self.to_dict(), indent=2, sort_keys=True) + "\n")

    @classmethod
    def load(cls, path: str | os.PathLike) -> "ConservativeParams":
        """Read a JSON file written by :meth:`save` (or by hand), validating every field."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as e:
            raise ConservativeParamsError(f"{path}: cannot read policy parameters ({e.strerror})") from None
        except UnicodeDecodeError as e:
            reason = f"not UTF-8 text: {e.reason} at byte {e.start}"
            raise ConservativeParamsError(f"{path}: not valid JSON ({reason})") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise ConservativeParamsError(f"{path}: not valid JSON (line {e.lineno}: {e.msg})") from None
        except (ValueError, RecursionError) as e:  # integers of over 4300 digits, absurd nesting
            reason = e if isinstance(e, ValueError) else "nested too deeply"
            raise ConservativeParamsError(f"{path}: not valid JSON ({reason})") from None
        return cls.from_dict(data, source=str(path))


def _is_finite(value: int | float) -> bool:
    try:
        return math.isfinite(value)
    except OverflowError:  # an integer too large for a float
        return False


def _check_number(name: str, value, low: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not _is_finite(value) or value < low:
        raise ConservativeParamsError(f"{name}: expected a finite number >= {low}, got {value!r}")


def _check_probability(name: str, value) -> None:
    _check_number(name, value, low=0.0)
    if value > 1.0:
        raise ConservativeParamsError(f"{name}: expected a probability in [0, 1], got {value!r}")


def reaches(confidence: float, threshold: float) -> bool:
    """Whether a probability reaches a threshold, compared at float32, the precision probabilities come in.

    A softmax output of exactly 0.7 is stored as float32 0.69999999; in float64 it would miss 0.7.
    """
    return bool(np.float32(confidence) >= np.float32(threshold))


@dataclass(frozen=True)
class _Reading:
    """A fresh prediction of one track after optional smoothing."""

    label: str
    confidence: float
    confident: bool


class ConservativePolicy:
    """The paper's conservative threshold policy (implements ``sg.control.Policy``)."""

    name = "conservative"

    def __init__(self, params: ConservativeParams = ConservativeParams()):
        self.params = params
        self.reset()

    def reset(self) -> None:
        """Forget every track and the action history (call between trials)."""
        self._last_pred_t: dict[int, float] = {}
        self._history: dict[int, deque[np.ndarray]] = {}
        self._latest_confident: dict[int, str] = {}
        self._last_seen: dict[int, float] = {}
        self._engage_since: dict[int, float] = {}
        self._last_stop_t = float("-inf")
        self._last_action_t = float("-inf")
        self._last_command: Command | None = None
        self._approach_track: int | None = None

    def decide(self, obs: GreeterObservation, now: float) -> Command | None:
        """One decision: HALT when stop or a safety backstop demands it, else at most one mapped behaviour."""
        now = float(now)
        fresh = self._ingest(obs, now)
        robot = obs.robot
        active = robot.moving or robot.busy

        new_stop = [tid for tid, r in fresh.items() if r.confident and r.label == STOP]
        if new_stop:
            r = fresh[new_stop[0]]
            return self._halt(obs, now, new_stop[0], f"stop p={r.confidence:.2f}")
        if active:
            standing = self._visible_stop_track(obs, now)
            if standing is not None:
                return self._halt(obs, now, standing, "stop still in force")
        if robot.moving:
            halt = self._backstop(obs, now)
            if halt is not None:
                return halt
            wait = self._interrupt_approach(obs, now, fresh)
            if wait is not None:
                return wait
        return self._act(obs, now, fresh)

    # --- memory ------------------------------------------------------------------------------

    def _ingest(self, obs: GreeterObservation, now: float) -> dict[int, _Reading]:
        """Read each person's prediction once; return the fresh ones by track id."""
        fresh: dict[int, _Reading] = {}
        for p in obs.people:
            self._last_seen[p.track_id] = max(self._last_seen.get(p.track_id, float("-inf")), float(p.last_seen))
            pred = p.prediction
            previous_t = self._last_pred_t.get(p.track_id, float("-inf"))
            if pred is None or not pred.t > previous_t:
                continue
            self._last_pred_t[p.track_id] = float(pred.t)
            if float(pred.t) - previous_t > self.params.dwell_gap_s:
                # No reading for a while (a blind spell): whatever the person did then is unknown, so
                # the non-interaction the dwell counts is not continuous; it starts again.
                self._engage_since.pop(p.track_id, None)
            probs = np.asarray(pred.fused, dtype=np.float64)
            if probs.ndim != 1 or probs.shape[0] != len(pred.classes) or not np.all(np.isfinite(probs)):
                continue  # a malformed prediction is never acted on
            hist = self._history.setdefault(p.track_id, deque(maxlen=self.params.smoothing_windows))
            if hist and hist[-1].shape != probs.shape:
                hist.clear()
            hist.append(probs)
            mean = np.mean(np.stack(hist), axis=0)
            k = int(np.argmax(mean))
            label, conf = pred.classes[k], float(mean[k])
            reading = _Reading(label, conf, label in BEHAVIOR_MAP and reaches(conf, self.params.threshold_for(label)))
            fresh[p.track_id] = reading
            if reading.confident:
                self._latest_confident[p.track_id] = label
                if label == STOP:
                    self._last_stop_t = max(self._last_stop_t, now)
            faint_stop = STOP in pred.classes and reaches(float(mean[pred.classes.index(STOP)]), self.params.stop_veto)
            if faint_stop:
                self._last_stop_t = max(self._last_stop_t, now)   # no approach starts for a while
            # The engage dwell counts continuous non-interaction: it starts at a confident face-gated
            # reading and ends at a confident reading of another class or at a faint stop, so neither
            # an uncertain window of idling nor the uncertain window where a scratch turns back into
            # idling restarts it, and a stop the recognizer half sees always does.
            if label in self.params.face_gated_classes:
                if reading.confident:
                    self._engage_since.setdefault(p.track_id, now)
            elif reading.confident or faint_stop or label == STOP:
                self._engage_since.pop(p.track_id, None)
        for p in obs.people:
            if not p.face_present:
                self._engage_since.pop(p.track_id, None)
        self._forget_old_tracks(now)
        return fresh

    def _forget_old_tracks(self, now: float, keep_s: float = 30.0) -> None:
        for tid in [t for t, seen in self._last_seen.items() if now - seen > keep_s]:
            for memory in (self._last_pred_t, self._history, self._latest_confident, self._last_seen, self._engage_since):
                memory.pop(tid, None)

    def _visible(self, p: PersonState, now: float) -> bool:
        return now - p.last_seen <= self.params.visible_within_s

    def _visible_stop_track(self, obs: GreeterObservation, now: float) -> int | None:
        """A person in view whose latest confident gesture is stop, if any."""
        for p in obs.people:
            if self._visible(p, now) and (self._latest_confident.get(p.track_id) == STOP or p.confident_label == STOP):
                return p.track_id
        return None

    def _stop_in_force(self, obs: GreeterObservation, now: float) -> bool:
        return now - self._last_stop_t < self.params.stop_memory_s or self._visible_stop_track(obs, now) is not None

    # --- decisions -----------------------------------------------------------------------------

    def _halt(self, obs: GreeterObservation, now: float, track_id: int | None, reason: str) -> Command | None:
        """HALT at once, unless the robot is already halted and still."""
        robot = obs.robot
        last = self._last_command
        already_halted = (
            last is not None and last.behavior == Behavior.HALT
            and robot.behavior == Behavior.HALT and not robot.moving and not robot.busy
        )
        if already_halted:
            return None
        p = obs.person(track_id)
        return self._issue(Command(Behavior.HALT, now, track_id, p.distance if p else float("nan"), reason=reason))

    def _backstop(self, obs: GreeterObservation, now: float) -> Command | None:
        """Safety HALTs while the base moves: someone too close, or the approached person gone."""
        for p in obs.people:
            if self._visible(p, now) and math.isfinite(p.distance) and p.distance < self.params.proximity_halt_m:
                return self._halt(obs, now, p.track_id, f"proximity {p.distance:.2f} m")
        if self.params.halt_on_target_lost and obs.robot.behavior in APPROACHING_BEHAVIORS and self._approach_track is not None:
            p = obs.person(self._approach_track)
            if p is None or not self._visible(p, now):
                return self._halt(obs, now, self._approach_track, "approached person lost")
        return None

    def _interrupt_approach(self, obs: GreeterObservation, now: float, fresh: dict[int, _Reading]) -> Command | None:
        """WAIT at once when the person being approached confidently signals unavailability."""
        if not self.params.wait_interrupts_approach or obs.robot.behavior not in APPROACHING_BEHAVIORS:
            return None
        r = fresh.get(self._approach_track) if self._approach_track is not None else None
        if r is None or not r.confident or BEHAVIOR_MAP[r.label][0] != Behavior.WAIT:
            return None
        p = obs.person(self._approach_track)
        return self._issue(Command(Behavior.WAIT, now, self._approach_track, p.distance if p else float("nan"),
                                   reason=f"{r.label} p={r.confidence:.2f} interrupts the approach"))

    def _act(self, obs: GreeterObservation, now: float, fresh: dict[int, _Reading]) -> Command | None:
        """The mapped behaviour for the target's fresh confident gesture, when every gate allows it."""
        params = self.params
        if now - max(self._last_action_t, obs.last_action_t) < params.cooldown_s:
            return None
        if (obs.robot.busy or obs.robot.moving) and not params.act_while_busy:
            return None
        p = obs.target_person
        if p is None or p.track_id not in fresh or not self._visible(p, now):
            return None
        r = fresh[p.track_id]
        if not r.confident or r.label == STOP:
            return None
        behavior, _ = BEHAVIOR_MAP[r.label]
        if r.label in params.face_gated_classes:
            since = self._engage_since.get(p.track_id)
            if not p.face_present or since is None or now - since < params.engage_dwell_s:
                return None
        stop_at = max(params.approach_stop_distance_m, SOCIAL_DISTANCE_M)
        if behavior in APPROACHING_BEHAVIORS:
            if self._stop_in_force(obs, now) or not math.isfinite(p.distance):
                return None
        return self._issue(Command(behavior, now, p.track_id, float(p.distance), stop_at=stop_at,
                                   reason=f"{r.label} p={r.confidence:.2f}"))

    def _issue(self, command: Command) -> Command:
        self._last_command = command
        self._last_action_t = command.t
        if command.behavior in APPROACHING_BEHAVIORS:
            self._approach_track = command.track_id
        elif command.behavior in (Behavior.HALT, Behavior.WAIT):
            self._approach_track = None
        return command
