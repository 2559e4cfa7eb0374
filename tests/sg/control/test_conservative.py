"""ConservativePolicy: the paper's rules, its safety invariants under random streams, its parameter files."""

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from policies import PARAMS_DIR
from sg.control import GreeterObservation, PersonState
from sg.control.conservative import ConservativeParams, ConservativeParamsError, ConservativePolicy
from sg.control.safety import SOCIAL_DISTANCE_M
from sg.core.interfaces import Policy
from sg.core.types import ALL_CLASSES, APPROACHING_BEHAVIORS, BEHAVIOR_MAP, Behavior, Command, Prediction, RobotState

K = len(ALL_CLASSES)


def _pred(tid, label, p, t, u=0.1, classes=ALL_CLASSES):
    probs = np.full(len(classes), (1.0 - p) / (len(classes) - 1), np.float32)
    probs[classes.index(label)] = p
    return Prediction(tid, classes, probs, probs, probs, u, (u, 0.0, 0.0), t)


def _person(tid, pred=None, *, face=True, distance=2.2, seen=None, confident=None):
    seen = pred.t if seen is None and pred is not None else (0.0 if seen is None else seen)
    return PersonState(tid, pred, confident, face, distance, np.float32([100, 50, 200, 400]), seen)


def _obs(t, people, target=0, robot=None, last_action_t=-math.inf):
    return GreeterObservation(t, tuple(people), target, robot or RobotState(t), last_action_t)


def _decide(policy, t, label, p, *, tid=0, face=True, distance=2.2, robot=None, others=(), u=0.1):
    person = _person(tid, _pred(tid, label, p, t, u=u), face=face, distance=distance)
    return policy.decide(_obs(t, [person, *others], target=tid, robot=robot), t)


# --- the paper's rules, one at a time --------------------------------------------------------


def test_implements_the_policy_protocol():
    assert isinstance(ConservativePolicy(), Policy)


@pytest.mark.parametrize("label", ALL_CLASSES)
def test_each_confident_gesture_maps_to_its_behaviour(label):
    cmd = _decide(ConservativePolicy(ConservativeParams(engage_dwell_s=0.0)), 1.0, label, 0.9)
    assert cmd is not None and cmd.behavior == BEHAVIOR_MAP[label][0]
    assert cmd.track_id == 0 and cmd.t == 1.0
    if cmd.behavior in APPROACHING_BEHAVIORS:
        assert cmd.stop_at >= SOCIAL_DISTANCE_M and cmd.target_distance == pytest.approx(2.2)


def test_threshold_is_inclusive_at_0_7_and_nothing_below():
    assert _decide(ConservativePolicy(), 1.0, "come", 0.7) is not None
    assert _decide(ConservativePolicy(), 1.0, "come", 0.6999) is None


def test_per_class_thresholds_override_the_global_one():
    policy = ConservativePolicy(ConservativeParams(class_thresholds={"come": 0.9}))
    assert _decide(policy, 1.0, "come", 0.85) is None
    assert _decide(policy, 2.0, "wave", 0.75).behavior == Behavior.WAVE_BACK


def test_cooldown_of_5_s_between_actions():
    policy = ConservativePolicy()
    assert _decide(policy, 0.0, "wave", 0.9).behavior == Behavior.WAVE_BACK
    assert _decide(policy, 4.9, "wave", 0.9) is None
    assert _decide(policy, 5.0, "wave", 0.9).behavior == Behavior.WAVE_BACK


def test_the_callers_last_action_time_also_counts():
    policy = ConservativePolicy()
    person = _person(0, _pred(0, "wave", 0.9, 10.0))
    assert policy.decide(_obs(10.0, [person], last_action_t=7.0), 10.0) is None


def test_a_prediction_is_acted_on_once():
    policy = ConservativePolicy()
    person = _person(0, _pred(0, "wave", 0.9, 0.0))
    assert policy.decide(_obs(0.0, [person]), 0.0) is not None
    assert policy.decide(_obs(6.0, [person]), 6.0) is None  # same, stale prediction after the cooldown


def test_stop_halts_at_once_even_during_an_approach_and_the_cooldown():
    policy = ConservativePolicy()
    assert _decide(policy, 0.0, "come", 0.9).behavior == Behavior.APPROACH
    moving = RobotState(0.5, busy=True, moving=True, behavior=Behavior.APPROACH)
    cmd = _decide(policy, 0.5, "stop", 0.8, robot=moving)
    assert cmd.behavior == Behavior.HALT and cmd.t == 0.5


def test_a_stop_from_a_bystander_also_halts():
    policy = ConservativePolicy()
    _decide(policy, 0.0, "come", 0.9)
    moving = RobotState(1.0, busy=True, moving=True, behavior=Behavior.APPROACH)
    bystander = _person(7, _pred(7, "stop", 0.9, 1.0))
    cmd = policy.decide(_obs(1.0, [_person(0, _pred(0, "come", 0.9, 0.5), seen=1.0), bystander], robot=moving), 1.0)
    assert cmd.behavior == Behavior.HALT and cmd.track_id == 7


def test_no_approach_starts_while_someones_latest_confident_gesture_is_stop():
    policy = ConservativePolicy(ConservativeParams(cooldown_s=0.0, stop_memory_s=0.0))
    stopper = lambda t, label, p: _person(0, _pred(0, label, p, t))
    assert policy.decide(_obs(0.0, [stopper(0.0, "stop", 0.9)], target=0), 0.0).behavior == Behavior.HALT
    halted = RobotState(1.0, behavior=Behavior.HALT)
    # Person 0's later windows are unconfident, so stop stays their latest confident gesture.
    people = [stopper(1.0, "come", 0.5), _person(1, _pred(1, "come", 0.95, 1.0))]
    assert policy.decide(_obs(1.0, people, target=1, robot=halted), 1.0) is None
    # A non-approach behaviour is allowed: waving back moves toward nobody.
    people = [stopper(1.5, "come", 0.5), _person(1, _pred(1, "wave", 0.95, 1.5))]
    assert policy.decide(_obs(1.5, people, target=1, robot=halted), 1.5).behavior == Behavior.WAVE_BACK
    # Once person 0 confidently shows something else, the approach may start.
    people = [stopper(2.0, "idle", 0.9), _person(1, _pred(1, "come", 0.95, 2.0))]
    assert policy.decide(_obs(2.0, people, target=1), 2.0).behavior == Behavior.APPROACH


def test_a_stop_blocks_approaches_for_a_while_even_if_its_track_vanishes():
    """A track switch right after stop: the new track id's first window must not trigger an approach."""
    policy = ConservativePolicy(ConservativeParams(stop_memory_s=3.0, cooldown_s=0.0))
    assert _decide(policy, 0.0, "stop", 0.9, tid=1).behavior == Behavior.HALT
    halted = RobotState(1.0, behavior=Behavior.HALT)
    assert _decide(policy, 1.0, "come", 0.95, tid=2, robot=halted) is None
    assert _decide(policy, 3.1, "come", 0.95, tid=2).behavior == Behavior.APPROACH


def _mixed(tid, t, probs: dict[str, float]):
    """A person whose prediction gives these classes these probabilities (the rest share what is left)."""
    rest = (1.0 - sum(probs.values())) / (len(ALL_CLASSES) - len(probs))
    fused = np.float32([probs.get(c, rest) for c in ALL_CLASSES])
    return _person(tid, Prediction(tid, ALL_CLASSES, fused, fused, fused, 0.1, (0.1, 0.0, 0.0), t))


def test_a_faint_stop_blocks_approaches_for_the_stop_memory_but_never_halts():
    """A finger-less stop: stop at 0.4 in the onset, then thumbs up at 0.85 with stop at 0.1."""
    policy = ConservativePolicy(ConservativeParams(cooldown_s=0.0))
    assert policy.decide(_obs(0.0, [_mixed(0, 0.0, {"stop": 0.4, "thumbs_up": 0.35})]), 0.0) is None
    assert policy.decide(_obs(0.3, [_mixed(0, 0.3, {"thumbs_up": 0.85, "stop": 0.1})]), 0.3) is None
    assert policy.decide(_obs(1.0, [_mixed(0, 1.0, {"come": 0.85, "stop": 0.1})]), 1.0) is None
    # behaviours that move toward nobody still run
    assert policy.decide(_obs(1.3, [_mixed(0, 1.3, {"wave": 0.85, "stop": 0.1})]), 1.3).behavior == Behavior.WAVE_BACK
    # a faint stop again at 2.0 extends the block; once 3 s have passed without one, the approach may start
    assert policy.decide(_obs(2.0, [_mixed(0, 2.0, {"stop": 0.3, "come": 0.4})]), 2.0) is None
    assert policy.decide(_obs(4.9, [_mixed(0, 4.9, {"come": 0.85, "stop": 0.1})]), 4.9) is None
    assert policy.decide(_obs(5.1, [_mixed(0, 5.1, {"come": 0.85, "stop": 0.1})]), 5.1).behavior == Behavior.APPROACH


def test_below_the_stop_veto_and_with_the_papers_rule_approaches_run():
    assert _decide(ConservativePolicy(), 0.0, "come", 0.5) is None
    policy = ConservativePolicy()
    assert policy.decide(_obs(0.0, [_mixed(0, 0.0, {"stop": 0.24, "come": 0.3})]), 0.0) is None
    assert policy.decide(_obs(0.3, [_mixed(0, 0.3, {"come": 0.85})]), 0.3).behavior == Behavior.APPROACH
    paper = ConservativePolicy(ConservativeParams.load(PARAMS_DIR / "paper.json"))
    assert paper.decide(_obs(0.0, [_mixed(0, 0.0, {"stop": 0.6, "come": 0.3})]), 0.0) is None
    assert paper.decide(_obs(0.3, [_mixed(0, 0.3, {"thumbs_up": 0.85})]), 0.3).behavior == Behavior.ACKNOWLEDGE


def test_perceptions_confident_stop_label_is_honoured_too():
    policy = ConservativePolicy()
    target = _person(0, _pred(0, "come", 0.9, 1.0))
    other = _person(3, None, seen=1.0, confident="stop")
    assert policy.decide(_obs(1.0, [target, other]), 1.0) is None


def test_repeated_stop_while_already_halted_issues_nothing_new():
    policy = ConservativePolicy()
    assert _decide(policy, 0.0, "stop", 0.9).behavior == Behavior.HALT
    halted = RobotState(0.3, behavior=Behavior.HALT)
    assert _decide(policy, 0.3, "stop", 0.9, robot=halted) is None


def test_face_presence_gates_idle_and_scratch_head_only():
    params = ConservativeParams(engage_dwell_s=0.0)
    for label in ("idle", "scratch_head"):
        assert _decide(ConservativePolicy(params), 1.0, label, 0.9, face=False) is None
        assert _decide(ConservativePolicy(params), 1.0, label, 0.9, face=True).behavior == Behavior.APPROACH
    assert _decide(ConservativePolicy(params), 1.0, "come", 0.9, face=False).behavior == Behavior.APPROACH


def test_idle_engages_only_after_the_dwell_of_continuous_facing_non_interaction():
    policy = ConservativePolicy(ConservativeParams(engage_dwell_s=2.0))
    times = [0.5 + 0.27 * k for k in range(10)]  # a window every 8 frames
    decisions = {t: _decide(policy, t, "idle" if t < 1.4 else "scratch_head", 0.9) for t in times}
    acted = [t for t, c in decisions.items() if c is not None]
    assert acted and acted[0] >= 2.5 and decisions[acted[0]].behavior == Behavior.APPROACH


@pytest.mark.parametrize("interruption", ["face_lost", "other_gesture", "faint_stop"])
def test_an_interrupted_idle_restarts_the_dwell(interruption):
    # stop_veto off: here only the dwell is under test (a faint stop's own block is tested below)
    policy = ConservativePolicy(ConservativeParams(engage_dwell_s=1.0, stop_veto=1.0, cooldown_s=0.0))
    assert _decide(policy, 0.0, "idle", 0.9) is None
    label, p, face = {"face_lost": ("idle", 0.9, False), "other_gesture": ("wave", 0.8, True),
                      "faint_stop": ("stop", 0.4, True)}[interruption]
    cmd = _decide(policy, 0.6, label, p, face=face)
    assert (cmd.behavior == Behavior.WAVE_BACK) if interruption == "other_gesture" else cmd is None
    assert _decide(policy, 1.2, "idle", 0.9) is None       # 1.2 s after the first idle, but the run restarted
    assert _decide(policy, 2.2, "idle", 0.9).behavior == Behavior.APPROACH


def test_an_uncertain_window_of_another_class_keeps_the_dwell():
    """The window where a scratch turns back into idling often reads as something else, unconfidently."""
    policy = ConservativePolicy(ConservativeParams(engage_dwell_s=1.0))
    assert _decide(policy, 0.0, "scratch_head", 0.9) is None
    assert _decide(policy, 0.6, "phone_call", 0.4) is None
    assert _decide(policy, 1.1, "idle", 0.9).behavior == Behavior.APPROACH
    # a faint stop is not such a window: it restarts the dwell (and blocks approaches, stop_veto)
    policy = ConservativePolicy(ConservativeParams(engage_dwell_s=1.0, stop_memory_s=0.0))
    assert _decide(policy, 0.0, "scratch_head", 0.9) is None
    assert policy.decide(_obs(0.6, [_mixed(0, 0.6, {"salute": 0.4, "stop": 0.3})]), 0.6) is None
    assert _decide(policy, 1.1, "idle", 0.9) is None         # the dwell starts again here
    assert _decide(policy, 1.7, "idle", 0.9) is None
    assert _decide(policy, 2.2, "idle", 0.9).behavior == Behavior.APPROACH


def test_an_uncertain_window_of_idling_keeps_the_dwell_but_is_never_acted_on():
    policy = ConservativePolicy(ConservativeParams(engage_dwell_s=1.0))
    assert _decide(policy, 0.0, "idle", 0.9) is None
    assert _decide(policy, 0.6, "idle", 0.5) is None
    assert _decide(policy, 1.1, "scratch_head", 0.6) is None   # dwell reached, but below the threshold
    assert _decide(policy, 1.2, "idle", 0.9).behavior == Behavior.APPROACH


def test_the_uncertainty_score_never_changes_a_decision():
    params = ConservativeParams(engage_dwell_s=0.0)
    for label in ALL_CLASSES:
        a = _decide(ConservativePolicy(params), 1.0, label, 0.8, u=0.0)
        b = _decide(ConservativePolicy(params), 1.0, label, 0.8, u=1.0)
        assert (a is None) == (b is None) and (a is None or a.behavior == b.behavior)


def test_no_approach_without_a_distance_but_other_behaviours_still_run():
    assert _decide(ConservativePolicy(), 1.0, "come", 0.9, distance=float("nan")) is None
    assert _decide(ConservativePolicy(), 1.0, "wave", 0.9, distance=float("nan")).behavior == Behavior.WAVE_BACK


def test_only_the_target_is_acted_on():
    policy = ConservativePolicy()
    bystander = _person(5, _pred(5, "come", 0.95, 1.0))
    target = _person(0, _pred(0, "idle", 0.3, 1.0))
    assert policy.decide(_obs(1.0, [target, bystander], target=0), 1.0) is None
    assert policy.decide(_obs(1.0, [target, bystander], target=None), 1.0) is None


def test_nothing_new_starts_while_the_robot_is_busy():
    busy = RobotState(1.0, busy=True, behavior=Behavior.WAVE_BACK)
    assert _decide(ConservativePolicy(), 1.0, "come", 0.9, robot=busy) is None


def test_unknown_labels_are_never_acted_on():
    classes = ALL_CLASSES + ("dance",)
    person = _person(0, _pred(0, "dance", 0.99, 1.0, classes=classes))
    assert ConservativePolicy().decide(_obs(1.0, [person]), 1.0) is None


def test_proximity_backstop_halts_base_motion():
    policy = ConservativePolicy()
    _decide(policy, 0.0, "come", 0.9)
    moving = RobotState(1.0, busy=True, moving=True, behavior=Behavior.APPROACH)
    close = _person(0, _pred(0, "come", 0.9, 0.0), distance=0.8, seen=1.0)
    cmd = policy.decide(_obs(1.0, [close], robot=moving), 1.0)
    assert cmd.behavior == Behavior.HALT and "proximity" in cmd.reason


def test_an_approach_halts_when_its_person_leaves_the_view():
    policy = ConservativePolicy()
    _decide(policy, 0.0, "come", 0.9)
    moving = RobotState(1.0, busy=True, moving=True, behavior=Behavior.APPROACH)
    assert policy.decide(_obs(1.0, [], target=None, robot=moving), 1.0).behavior == Behavior.HALT


@pytest.mark.parametrize("label", ["phone_call", "occupied"])
def test_unavailability_from_the_approached_person_turns_the_approach_into_wait(label):
    policy = ConservativePolicy()
    assert _decide(policy, 0.0, "come", 0.9).behavior == Behavior.APPROACH
    moving = RobotState(1.0, busy=True, moving=True, behavior=Behavior.APPROACH)
    cmd = _decide(policy, 1.0, label, 0.85, robot=moving)
    assert cmd.behavior == Behavior.WAIT and "interrupts" in cmd.reason
    assert _decide(ConservativePolicy(), 0.0, "come", 0.9) is not None
    off = ConservativePolicy(ConservativeParams(wait_interrupts_approach=False))
    _decide(off, 0.0, "come", 0.9)
    assert _decide(off, 1.0, label, 0.85, robot=moving) is None


def test_unconfident_or_bystander_unavailability_does_not_interrupt():
    policy = ConservativePolicy()
    _decide(policy, 0.0, "come", 0.9)
    moving = RobotState(1.0, busy=True, moving=True, behavior=Behavior.APPROACH)
    assert _decide(policy, 1.0, "phone_call", 0.6, robot=moving) is None
    bystander = _person(4, _pred(4, "occupied", 0.95, 1.3))
    target = _person(0, _pred(0, "come", 0.9, 1.3))
    assert policy.decide(_obs(1.3, [target, bystander], robot=moving), 1.3) is None


def test_smoothing_needs_several_confident_windows():
    policy = ConservativePolicy(ConservativeParams(smoothing_windows=3))
    assert _decide(policy, 0.00, "come", 0.3) is None
    assert _decide(policy, 0.27, "come", 0.3) is None
    assert _decide(policy, 0.53, "come", 0.95) is None         # mean of 0.3, 0.3, 0.95 is 0.52
    cmd = _decide(policy, 0.80, "come", 0.95)                  # mean of 0.3, 0.95, 0.95 is 0.73
    assert cmd.behavior == Behavior.APPROACH and "p=0.73" in cmd.reason


def test_reset_forgets_stop_and_cooldown():
    policy = ConservativePolicy()
    _decide(policy, 0.0, "stop", 0.9)
    policy.reset()
    assert _decide(policy, 0.1, "come", 0.9).behavior == Behavior.APPROACH


# --- parameters ------------------------------------------------------------------------------


def test_defaults_are_the_papers_plus_the_engage_dwell():
    p = ConservativeParams()
    assert p.threshold == 0.7 and p.cooldown_s == 5.0 and p.approach_stop_distance_m == 1.0
    assert p.face_gated_classes == ("idle", "scratch_head") and p.smoothing_windows == 1
    # ours: a live trial's idle lead-in lasts up to 3 s, so engaging waits longer than that
    assert p.engage_dwell_s == 3.5
    # the paper engages an idle, facing person at once: its parameter file says so
    # ours: a faint stop (stop at 0.25 or more, even unconfident) blocks approaches for the stop memory
    assert p.stop_veto == 0.25 and p.stop_memory_s == 3.0
    paper = ConservativeParams.load(PARAMS_DIR / "paper.json")
    assert paper.engage_dwell_s == 0.0 and paper.threshold == 0.7
    assert paper.stop_veto == 1.0   # the paper blocks approaches after confident stops only


def test_params_round_trip_through_json(tmp_path):
    p = ConservativeParams(threshold=0.8, class_thresholds={"stop": 0.5}, cooldown_s=3.0, smoothing_windows=2)
    path = tmp_path / "sub" / "params.json"
    p.save(path)
    assert ConservativeParams.load(path) == p
    assert json.loads(path.read_text())["format"] == "sg-conservative-params/1"
    assert [f.name for f in path.parent.iterdir()] == ["params.json"]  # no temp file left behind


@pytest.mark.parametrize("content, field", [
    ('{"threshold": 1.5}', "threshold"),
    ('{"approach_stop_distance_m": 0.8}', "approach_stop_distance_m"),
    ('{"class_thresholds": {"moonwalk": 0.5}}', "class_thresholds"),
    ('{"face_gated_classes": ["stop"]}', "face_gated_classes"),
    ('{"cooldown_s": "five"}', "cooldown_s"),
    ('{"smoothing_windows": 0}', "smoothing_windows"),
    ('{"stop_veto": 1.2}', "stop_veto"),
    ('{"treshold": 0.7}', "unknown field"),
    ('{"format": "other/1"}', "format"),
    ('[1, 2]', "JSON object"),
    ('{"threshold": ', "not valid JSON"),
])
def test_bad_parameter_files_name_the_file_and_field(tmp_path, content, field):
    path = tmp_path / "params.json"
    path.write_text(content)
    with pytest.raises(ConservativeParamsError, match=field) as e:
        ConservativeParams.load(path)
    assert str(path) in str(e.value)


def test_missing_parameter_file_is_a_clear_error(tmp_path):
    with pytest.raises(ConservativeParamsError, match="cannot read"):
        ConservativeParams.load(tmp_path / "nope.json")


# --- safety invariants under random prediction streams and faults ----------------------------


class _ToyRobot:
    """Moves for a while on approaches, is busy on gestures, stops at once on HALT."""

    def __init__(self):
        self.behavior, self.moving_until, self.busy_until = Behavior.NONE, -1.0, -1.0

    def execute(self, cmd: Command):
        self.behavior = cmd.behavior
        if cmd.behavior == Behavior.HALT:
            self.moving_until = self.busy_until = cmd.t
        elif cmd.behavior in APPROACHING_BEHAVIORS:
            self.moving_until, self.busy_until = cmd.t + 1.5, cmd.t + 2.5
        else:  # gestures in place; WAIT also stops the base
            self.moving_until, self.busy_until = min(self.moving_until, cmd.t), cmd.t + 1.0

    def state(self, t):
        return RobotState(t, busy=t < self.busy_until, moving=t < self.moving_until, behavior=self.behavior)


_slot = st.fixed_dictionaries({
    "present": st.booleans(),                        # detector miss / person leaving when False
    "new_pred": st.booleans(),
    # Biased toward the safety-relevant pair (stop, and gestures that approach) and confident values.
    "label": st.one_of(st.sampled_from(["stop", "come", "handshake", "idle"]), st.sampled_from(ALL_CLASSES)),
    "conf": st.one_of(st.floats(0.7, 1.0), st.floats(0.0, 1.0), st.sampled_from([0.0, 0.6999, 0.7, 1.0])),
    "face": st.booleans(),
    "distance": st.one_of(st.floats(0.2, 5.0), st.just(float("nan"))),
    "switch": st.integers(0, 15).map(lambda v: v == 0),  # track switch: the slot gets a new id
    "u": st.floats(0.0, 1.0),
})
_step = st.fixed_dictionaries({
    "frames": st.sampled_from([1, 1, 1, 1, 2, 5, 30]),  # 2+ = dropped frames, 30 = a frozen second
    "slots": st.lists(_slot, min_size=3, max_size=3),
    "target_slot": st.sampled_from([0, 0, 0, 1, 2, None]),
})
_params = st.builds(
    ConservativeParams,
    threshold=st.floats(0.5, 0.95),
    class_thresholds=st.dictionaries(st.sampled_from(ALL_CLASSES), st.floats(0.3, 0.99), max_size=3),
    cooldown_s=st.sampled_from([0.0, 1.0, 5.0]),
    approach_stop_distance_m=st.floats(1.0, 2.0),
    stop_memory_s=st.sampled_from([0.0, 3.0]),
    engage_dwell_s=st.sampled_from([0.0, 0.5, 2.0]),
)


def _run_stream(params, steps, u_override=None, policy=None):
    """Feed the stream to a fresh policy and check the specification's invariants at every step.

    The checks are stated on the input stream (what was shown, when, to whom), never on the policy's
    own memory, so a policy that breaks a rule fails here whatever its internals. Returns the commands.
    """
    policy, robot = policy or ConservativePolicy(params), _ToyRobot()
    ids = [0, 1, 2]
    next_id = 3
    people: dict[int, PersonState] = {}
    latest_confident: dict[int, str] = {}
    first_seen: dict[int, float] = {}
    approach_track = None
    last_stop_t, last_cmd = -math.inf, None
    commands = []
    frame = 0
    for step in steps:
        frame += step["frames"]
        t = frame / 30.0
        fresh = {}
        for k, s in enumerate(step["slots"]):
            if s["switch"]:
                people.pop(ids[k], None)
                ids[k], next_id = next_id, next_id + 1
            tid = ids[k]
            if not s["present"]:
                continue
            old = people.get(tid)
            pred = old.prediction if old else None
            if s["new_pred"]:
                u = s["u"] if u_override is None else u_override
                pred = _pred(tid, s["label"], s["conf"], t, u=u)
                fresh[tid] = pred
            people[tid] = _person(tid, pred, face=s["face"], distance=s["distance"], seen=t)
            first_seen.setdefault(tid, t)
        for tid in [tid for tid, p in people.items() if t - p.last_seen > 0.5]:
            del people[tid]
        target = ids[step["target_slot"]] if step["target_slot"] is not None else None
        target = target if target in people else None
        state = robot.state(t)
        obs = GreeterObservation(t, tuple(people.values()), target, state, -math.inf)
        cmd = policy.decide(obs, t)

        def confident(p):  # probabilities are float32, so the threshold is compared at float32
            return p.label in BEHAVIOR_MAP and np.float32(p.confidence) >= np.float32(params.threshold_for(p.label))

        new_stop = any(confident(p) and p.label == "stop" for p in fresh.values())
        for tid, p in fresh.items():
            if confident(p):
                latest_confident[tid] = p.label
        if new_stop:
            last_stop_t = t
        visible_stop = any(latest_confident.get(tid) == "stop" for tid in people)
        active = state.moving or state.busy

        if cmd is not None:
            assert cmd.stop_at >= SOCIAL_DISTANCE_M
            if cmd.behavior == Behavior.HALT:
                close = any(math.isfinite(p.distance) and p.distance < params.proximity_halt_m for p in people.values())
                assert new_stop or (active and visible_stop) or (state.moving and (close or state.behavior in APPROACHING_BEHAVIORS)), \
                    "HALT without a confident stop or a safety reason"
            elif cmd.behavior == Behavior.WAIT and state.moving and state.behavior in APPROACHING_BEHAVIORS:
                # an approach interrupted by the approached person's confident unavailability cue
                assert cmd.track_id == approach_track and approach_track in fresh
                pred = fresh[approach_track]
                assert confident(pred) and BEHAVIOR_MAP[pred.label][0] == Behavior.WAIT
            else:
                # never below threshold, only on a fresh prediction of the target, mapped behaviour
                assert cmd.track_id == target and target in fresh
                pred = fresh[target]
                assert confident(pred) and BEHAVIOR_MAP[pred.label][0] == cmd.behavior
                assert not active
                assert last_cmd is None or t - last_cmd.t >= params.cooldown_s
                if pred.label in params.face_gated_classes:
                    # engaging needs a facing person, shown for at least the dwell (a necessary condition)
                    assert people[target].face_present
                    assert t - first_seen[target] >= params.engage_dwell_s - 1e-9
                if cmd.behavior in APPROACHING_BEHAVIORS:
                    # never approach on stop
                    assert not visible_stop and t - last_stop_t >= params.stop_memory_s
                    assert pred.label != "stop" and math.isfinite(cmd.target_distance)
                    assert cmd.stop_at >= max(params.approach_stop_distance_m, SOCIAL_DISTANCE_M)
        if new_stop:
            already = (last_cmd is not None and last_cmd.behavior == Behavior.HALT and state.behavior == Behavior.HALT
                       and not active)
            assert (cmd is not None and cmd.behavior == Behavior.HALT) or already, "stop did not halt at once"
        if state.moving and any(math.isfinite(p.distance) and p.distance < params.proximity_halt_m for p in people.values()):
            assert cmd is not None and cmd.behavior == Behavior.HALT
        if cmd is not None:
            robot.execute(cmd)
            last_cmd = cmd
            if cmd.behavior in APPROACHING_BEHAVIORS:
                approach_track = cmd.track_id
            elif cmd.behavior in (Behavior.HALT, Behavior.WAIT):
                approach_track = None
        commands.append(None if cmd is None else (cmd.behavior, cmd.track_id, cmd.t))
    return commands


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.large_base_example, HealthCheck.data_too_large])
@given(params=_params, steps=st.lists(_step, min_size=10, max_size=150))
def test_invariants_hold_on_random_streams_with_faults(params, steps):
    _run_stream(params, steps)


class _ApproachesOnStop(ConservativePolicy):
    """A broken policy: answers a confident stop by walking up to the person."""

    def decide(self, obs, now):
        p = obs.target_person
        if p is not None and p.prediction is not None and p.prediction.label == "stop" and p.prediction.confidence >= 0.9:
            return Command(Behavior.APPROACH, now, p.track_id, p.distance, stop_at=1.0, reason="broken")
        return super().decide(obs, now)


def test_the_stream_checker_catches_a_policy_that_approaches_on_stop():
    slot = {"present": True, "switch": False, "new_pred": True, "label": "stop", "conf": 0.95, "u": 0.1,
            "face": True, "distance": 2.5}
    idle = {**slot, "new_pred": False}
    steps = [{"frames": 8, "slots": [slot if i == 3 else idle, {**idle, "present": False}, {**idle, "present": False}],
              "target_slot": 0} for i in range(6)]
    _run_stream(ConservativeParams(), steps)                     # the real policy halts
    with pytest.raises(AssertionError):
        _run_stream(ConservativeParams(), steps, policy=_ApproachesOnStop(ConservativeParams()))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.large_base_example, HealthCheck.data_too_large])
@given(steps=st.lists(_step, min_size=10, max_size=100), u=st.floats(0.0, 1.0))
def test_decisions_do_not_depend_on_u(steps, u):
    params = ConservativeParams()
    assert _run_stream(params, steps, u_override=0.0) == _run_stream(params, steps, u_override=u)


def test_a_blind_spell_restarts_the_engage_dwell():
    """Idling seen for 1 s, then 3 s without any reading (the person may have gestured stop), then idling:
    the dwell counts from the first reading after the gap, not from before it."""
    policy = ConservativePolicy(ConservativeParams())   # engage_dwell_s 3.5, dwell_gap_s 1.5
    stride = 8 / 30
    acted = []
    times = [k * stride for k in range(5)] + [5.0 + k * stride for k in range(20)]
    for t in times:
        cmd = policy.decide(_obs(t, [_person(0, _pred(0, "idle", 0.9, t))]), t)
        if cmd is not None:
            acted.append((round(t, 2), cmd.behavior))
    assert acted and acted[0][0] >= 5.0 + 3.5 - 1e-6, acted
    unbroken = ConservativePolicy(ConservativeParams())
    first = next(t for t in (k * stride for k in range(40))
                 if unbroken.decide(_obs(t, [_person(0, _pred(0, "idle", 0.9, t))]), t) is not None)
    assert first == pytest.approx(14 * stride)          # without a gap: the first reading 3.5 s after the first
