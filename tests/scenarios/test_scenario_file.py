"""Scenario files: the shipped ones parse, bad ones give one line naming file and field, and a scenario reaches the world."""

from __future__ import annotations

import math
from dataclasses import replace
from importlib import resources

import numpy as np
import pytest

from scenarios.greeter import GreeterConfig, apply_scenario, build_parser, build_specs, config_from_args, main
from scenarios.scenario_file import (FAULT_PARAMETERS, FULL_WORLD_FAULTS, ScenarioError, explicit_options, load_scenario,
                                     parse_scenario, shipped_scenarios)
from scenarios.trial import BystanderConfig, TrialConfig, TrialSpec, placement
from sg.core.types import Behavior
from sim.scene import PropSpec
from sim.world import WorldConfig

CONDITIONS = ("paper", "far", "side-on", "occluded", "dim", "crowd", "faults")


def greeter_config(*argv: str) -> GreeterConfig:
    """The greeter's config for a command line, with the override rule applied."""
    args, explicit = explicit_options(build_parser(), list(argv))
    return config_from_args(args, explicit)


def write(tmp_path, text: str, name: str = "bad.toml") -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


# --- the shipped files --------------------------------------------------------------------------------


@pytest.mark.parametrize("name", CONDITIONS)
def test_every_shipped_condition_parses_and_says_what_it_tests(name):
    scenario = load_scenario(name)
    assert scenario.name == name and scenario.source == f"scenarios/conditions/{name}.toml"
    assert scenario.description.startswith(f"{name}:") and len(scenario.description.splitlines()) >= 2
    assert scenario.summary.endswith(".") and not scenario.summary.startswith(f"{name}:")


def test_the_shipped_files_live_in_the_package():
    assert set(CONDITIONS) <= set(shipped_scenarios())
    folder = resources.files("scenarios.conditions")
    assert all(folder.joinpath(f"{name}.toml").is_file() for name in shipped_scenarios())


def test_a_bare_name_resolves_from_the_package_not_the_working_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "crowd").write_text("colour = 1\n")
    (tmp_path / "crowd.toml").write_text("[placement]\ndistance_m = 3.0\n")
    assert len(load_scenario("crowd").trial.bystanders) == 3                 # the shipped file
    local = load_scenario("crowd.toml")                                      # a path: the local file
    assert local.source == "crowd.toml" and local.trial.distance_range_m == (3.0, 3.0) and not local.trial.bystanders


def test_paper_is_todays_defaults():
    paper = load_scenario("paper")
    assert paper.trial == TrialConfig() and paper.world == WorldConfig() and paper.faults == {}
    defaults = GreeterConfig()
    assert paper.protocol == {k: getattr(defaults, k) for k in ("participants", "trials", "seed", "sensing", "pool")}
    assert replace(apply_scenario(defaults, paper), scenario=None) == defaults
    plain = build_specs(greeter_config("--participants", "1", "--trials", "1", "--gestures", "wave", "stop"))
    under = build_specs(greeter_config("--scenario", "paper", "--participants", "1", "--trials", "1", "--gestures", "wave,stop"))
    for a, b in zip(plain, under, strict=True):
        assert (a.seed, a.gesture, a.bearing, a.facing, a.walk_in, a.bystanders, a.faults) == \
               (b.seed, b.gesture, b.bearing, b.facing, b.walk_in, b.bystanders, b.faults)
        assert np.array_equal(a.recording.joints, b.recording.joints)


# --- mapping onto the configs -------------------------------------------------------------------------

FULL = """
# full: every section.
[protocol]
participants = 2
gestures = ["wave", "stop"]
sensing = "ground-truth"

[placement]
distance_m = [3.0, 3.5]
bearing_deg = [-10, 20]
facing_deg = 45
walk_in = true

[timing]
lead_in_s = 1.0
action_timeout_s = 15

[world]
variant = "outdoor"
light_jitter = 0.25
walk_speed_m_s = 0.8

[[world.props]]
kind = "screen"
x_m = 1.5
y_m = -0.4
yaw_deg = 90

[[bystanders]]
count = 2
distance_m = [2.0, 4.0]
bearing_deg = [-20, 20]

[[bystanders]]
distance_m = 5
activity = "wave"

[faults.zero_confidence]
span = [1.0, 1.5]

[faults.crossing_person]
distance_m = 1.5
speed_m_s = 1.0
start_s = 2
"""


def test_a_scenario_maps_onto_the_trial_and_world_configs():
    s = parse_scenario(FULL, "full.toml")
    assert s.name == "full" and s.summary == "every section."
    assert s.protocol == {"participants": 2, "gestures": ("wave", "stop"), "sensing": "ground-truth"}
    lean = BystanderConfig(distance_range_m=(2.0, 4.0), bearing_range_rad=(math.radians(-20), math.radians(20)))
    assert s.trial == TrialConfig(distance_range_m=(3.0, 3.5), bearing_range_rad=(math.radians(-10), math.radians(20)),
                                  facing_range_rad=(math.radians(45), math.radians(45)), walk_in=True,
                                  bystanders=(lean, lean, BystanderConfig(distance_range_m=(5.0, 5.0), activity="wave")),
                                  lead_in_range_s=(1.0, 1.0), action_timeout_s=15.0)
    assert s.world == WorldConfig(variant="outdoor", light_jitter=0.25, walk_speed=0.8, max_people=5,
                                  props=(PropSpec("screen", 1.5, -0.4, math.radians(90)),))
    assert s.faults == {"zero_confidence": {"span": [1.0, 1.5]},
                        "crossing_person": {"distance_m": 1.5, "speed_m_s": 1.0, "start_s": 2.0}}


def test_flags_given_on_the_command_line_win_over_the_file(tmp_path):
    path = write(tmp_path, "[protocol]\nparticipants = 1\ntrials = 2\ngestures = [\"wave\"]\n", "p.toml")
    from_file = greeter_config("--scenario", path)
    assert (from_file.participants, from_file.trials, from_file.gestures) == (1, 2, ("wave",))
    # given explicitly, a flag wins even when it spells its own default
    flagged = greeter_config("--scenario", path, "--trials", "3", "--gestures", "stop")
    assert (flagged.participants, flagged.trials, flagged.gestures) == (1, 3, ("stop",))
    assert flagged.scenario == path and greeter_config().scenario is None


def test_the_run_sensing_reaches_the_scenario_world():
    config = greeter_config("--scenario", "occluded", "--sensing", "ground-truth")
    assert config.world.sensing == "ground-truth" and config.world.props[0].kind == "pillar"


def test_the_avatar_and_noise_model_come_from_the_file_or_the_flags(tmp_path):
    path = write(tmp_path, '[world]\navatar = "mesh"\nnoise_model = "fitted"\n', "looks.toml")
    config = greeter_config("--scenario", path)
    assert (config.world.avatar, config.world.noise_model) == ("mesh", "fitted")
    config = greeter_config("--scenario", path, "--avatar", "capsule")
    assert (config.world.avatar, config.world.noise_model) == ("capsule", "fitted")
    config = greeter_config("--avatar", "mesh", "--noise-model", "fitted")
    assert (config.world.avatar, config.world.noise_model) == ("mesh", "fitted")
    assert greeter_config().world == WorldConfig()
    with pytest.raises(ScenarioError, match="world.avatar"):
        load_scenario(write(tmp_path, '[world]\navatar = "robot"\n'))


def test_every_full_world_fault_takes_the_parameters_its_injector_reads():
    from scenarios.faults.plan import draw_plan

    assert set(FAULT_PARAMETERS) == set(FULL_WORLD_FAULTS)
    seen = set()
    for index in range(200):
        plan = draw_plan(0, index, "full")
        for name in plan.faults:
            assert set(FAULT_PARAMETERS[name]) <= set(plan.params[name]), name
            seen.add(name)
    assert seen == set(FULL_WORLD_FAULTS)


# --- bad files -----------------------------------------------------------------------------------------

BAD = [
    ("[placement]\ndistance_m = [5.0, 2.0]\n", "placement.distance_m: [5.0, 2.0] must be increasing"),
    ("[placement]\ndistance = 2.0\n", "placement.distance: unknown key; known: distance_m, bearing_deg, facing_deg, walk_in"),
    ("colour = 1\n", "colour: unknown key; known: protocol, placement, timing, world, bystanders, faults"),
    ("[[bystanders]]\ndistance_m = 2.0\nwho = 1\n", "bystanders[0].who: unknown key; known: count,"),
    ("[faults.gremlins]\np = 1\n", "faults.gremlins: unknown key; known: dropped_frames,"),
    ("[faults.dropped_frames]\nrate = 0.1\n", "faults.dropped_frames.rate: unknown key; known: p"),
    ("[placement]\ndistance_m = \"far\"\n", "placement.distance_m: expected a number or [low, high] in m, got \"far\""),
    ("[placement]\nwalk_in = 1\n", "placement.walk_in: expected true or false, got 1"),
    ("[protocol]\ntrials = 2.5\n", "protocol.trials: expected an integer, got 2.5"),
    ("[world]\nprops = 3\n", "world.props: expected an array of tables ([[world.props]]), got 3"),
    ("[placement]\ndistance_m = 0.8\n", "placement.distance_m: 0.8 is out of range: must be > 1 and <= 30 m"),
    ("[world]\nlight_jitter = 1.5\n", "world.light_jitter: 1.5 is out of range: must be >= 0 and <= 0.9"),
    ("[faults.dropped_frames]\np = 1.2\n", "faults.dropped_frames.p: 1.2 is out of range"),
    ("[faults.frozen_camera]\nspan = [2.0, 2.0]\n", "faults.frozen_camera.span: [2.0, 2.0] must be increasing"),
    ("[faults.depth_spike]\np = 0.1\n", "faults.depth_spike.offset_m: missing (required)"),
    ("[world]\nvariant = \"moon\"\n", "world.variant: \"moon\" is not one of indoor, outdoor"),
    ("[[world.props]]\nkind = \"tree\"\nx_m = 1\ny_m = 0\n", "world.props[0].kind: \"tree\" is not one of table, pillar, screen"),
    ("[protocol]\ngestures = [\"wave\", \"dance\"]\n", "protocol.gestures: unknown \"dance\"; known: come,"),
    ("[[bystanders]]\ncount = 5\ndistance_m = 3\n[[bystanders]]\ncount = 4\ndistance_m = 4\n",
     "bystanders: 9 people in all (counts added up); at most 8"),
    ("[placement]\ndistance_m = [2.0, 2.5\n", "line 2: invalid TOML:"),
    ("[placement]\nbearing_deg = 10\n\n[placement]\nfacing_deg = 0\n", "line 4: invalid TOML:"),
]


@pytest.mark.parametrize("text,expected", BAD, ids=[e.split(":")[0] for _, e in BAD])
def test_a_bad_file_is_one_line_naming_the_file_and_the_field(tmp_path, text, expected):
    path = write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {expected}") and "\n" not in message, message


def test_an_unknown_shipped_name_lists_the_shipped_ones():
    with pytest.raises(ScenarioError, match=r"^nope: no shipped scenario of that name; shipped: crowd, "):
        load_scenario("nope")
    with pytest.raises(ScenarioError, match=r"^missing/far\.toml: no such file"):
        load_scenario("missing/far.toml")


def test_greeter_exits_2_with_the_one_line_and_no_traceback(tmp_path, capsys):
    path = write(tmp_path, "[placement]\ndistance_m = [5.0, 2.0]\n", "far.toml")
    assert main(["--scenario", path, "--out", str(tmp_path / "runs"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err == f"error: {path}: placement.distance_m: [5.0, 2.0] must be increasing\n"
    assert not (tmp_path / "runs").exists()


def test_the_conditions_command_refuses_a_bad_file_before_running_anything(tmp_path, capsys):
    from scenarios.conditions.__main__ import main as conditions

    path = write(tmp_path, "[world]\nvariant = \"moon\"\n")
    assert conditions(["--scenarios", "paper", path, "--out", str(tmp_path / "runs"), "--no-progress"]) == 2
    assert capsys.readouterr().err == f"error: {path}: world.variant: \"moon\" is not one of indoor, outdoor\n"
    assert not (tmp_path / "runs").exists()


# --- a scenario reaches the trials and the world --------------------------------------------------------


def test_crowd_places_its_bystanders_in_the_world():
    from sim.world import PersonSpec, World

    config = greeter_config("--scenario", "crowd", "--participants", "1", "--trials", "1", "--gestures", "wave", "stop")
    specs = build_specs(config)
    assert len(specs) == 2 and all(len(s.bystanders) == 3 for s in specs)
    assert [s.bystanders[0].distance for s in specs] != [s.bystanders[1].distance for s in specs]   # drawn per trial
    spec = specs[0]
    assert {b.recording.participant for b in spec.bystanders} <= {"live02", "live03", "live04", "live05"}
    with World(config.world, seed=config.seed) as world:
        distance = placement(spec, config.trial)
        world.reset([PersonSpec(spec.recording, distance, spec.bearing, spec.facing), *spec.bystanders], seed=spec.seed)
        assert len(world.people) == 4 and len(world.avatars) == 4          # slots compiled up front
        for i, b in enumerate(spec.bystanders, start=1):
            assert world.person_distance(i) == pytest.approx(b.distance, abs=0.1)
            assert abs(b.bearing) <= math.radians(25) + 1e-9 and 2.0 <= b.distance <= 3.5
        xy = np.array([world.keypoints_3d(i)[[11, 12], :2].mean(0) for i in range(4)])
        gaps = [np.linalg.norm(xy[i] - xy[j]) for i in range(4) for j in range(i)]
        assert min(gaps) > 0.6
        assert len(world.detector.detect(world.camera.read()).xyxy) >= 3   # in the head camera's view


def test_side_on_trials_face_away_and_no_action_is_their_answer_to_idle():
    from scenarios.metrics import score_trial

    specs = build_specs(greeter_config("--scenario", "side-on", "--participants", "1", "--trials", "1", "--gestures", "idle"))
    assert specs[0].facing == pytest.approx(math.pi / 2)
    record = score_trial(trial=0, participant="live01", gesture="idle", take=0, distance_m=2.2, facing=specs[0].facing,
                         stroke=(1.0, 2.0), windows=[], actions=[], first_action_completed=False, min_distance_m=2.2,
                         contacts=0, dropped_frames=0, duration_s=5.0, sensing="rendered")
    assert record.success


def test_the_faults_scenario_gives_every_trial_its_plan():
    config = greeter_config("--scenario", "faults", "--participants", "1", "--trials", "1", "--gestures", "wave", "come")
    specs = build_specs(config)
    for spec in specs:
        assert spec.faults.faults == ("depth_spike", "detector_misses", "dropped_frames", "odometry_drift")
        assert spec.faults.params == config.faults and spec.faults.seed == spec.seed
    assert specs[0].faults.seed != specs[1].faults.seed


def test_a_closed_loop_runs_each_trials_fault_plan_and_clean_trials_stay_clean(kinematic_world, scripted):
    from scenarios.faults.injectors import FaultHub, FaultyCamera
    from scenarios.faults.plan import FaultPlan
    from scenarios.trial import ClosedLoop
    from sg.control.conservative import ConservativePolicy
    from sg.perception.stack import PerceptionStack
    from sg.perception.tracking import BotSortTracker
    from sg.runtime.loop import GreeterLoop
    from sim.motion.recording import Recording

    world, hub = kinematic_world(), FaultHub()
    recognizer = scripted(lambda t, tid: ("wave", 0.95))
    camera = FaultyCamera(world.camera, hub, lambda: world.t)
    loop = GreeterLoop(camera, PerceptionStack(world.detector, BotSortTracker(), world.pose_estimator, recognizer),
                       ConservativePolicy(), world.robot, clock=lambda: world.t)
    closed = ClosedLoop(world=world, loop=loop, recognizer=recognizer, fault_hub=hub)
    rec = Recording(joints=np.zeros((60, 133, 3), np.float32), fps=30.0, label="wave", participant="live01",
                    phases=np.array([[0.5, 1.5]], np.float32), meta={})
    spec = TrialSpec(index=0, participant="live01", gesture="wave", take=0, recording=rec, seed=3, distance_m=2.2)
    blind = closed.run(replace(spec, faults=FaultPlan(3, ("dropped_frames",), {"dropped_frames": {"p": 1.0}})),
                       TrialConfig(decision_timeout_s=0.5))
    assert blind.first_action == "" and blind.dropped_frames > 50
    clean = closed.run(spec, TrialConfig(decision_timeout_s=0.5))
    assert clean.dropped_frames == 0 and clean.first_action == "wave_back"


def test_make_closed_loop_puts_the_fault_injectors_on_every_edge(checkpoint):
    from scenarios.faults.injectors import DriftingLink, FaultyCamera, FaultyDetector, FaultyPose, FaultyTracker
    from scenarios.trial import make_closed_loop
    from sg.runtime.backends import load_recognizer

    closed = make_closed_loop(load_recognizer(checkpoint), sensing="ground-truth", faults=True,
                              world_config=load_scenario("occluded").world)
    try:
        stack = closed.loop.perception
        assert isinstance(closed.loop.camera, FaultyCamera) and isinstance(stack.detector, FaultyDetector)
        assert isinstance(stack.tracker, FaultyTracker) and isinstance(stack.pose_estimator, FaultyPose)
        assert isinstance(closed.loop.robot.link, DriftingLink) and closed.fault_hub is not None
        assert closed.world.config.props[0].kind == "pillar" and closed.world.config.sensing == "ground-truth"
    finally:
        closed.close()


def test_a_walk_in_recording_starts_in_place_when_recording_start_says():
    from scenarios.trial import recording_start
    from sim.motion.gestures import perform
    from sim.motion.participants import make_pool
    from sim.world import PersonSpec, World

    rec = perform(make_pool("live", 1)[0], "wave", 0, lead_in_s=1.0, jitter_lead_in=False)
    spec = TrialSpec(index=0, participant="live01", gesture="wave", take=0, recording=rec, seed=1, distance_m=2.2,
                     walk_in=True)
    with World(WorldConfig(robot_dynamics=False), seed=0) as world:
        world.reset([PersonSpec(rec, 2.2, 0.0)])
        standing = world.keypoints_3d(0).copy()
        world.reset([PersonSpec(rec, 2.2, 0.0, walk_in=True)])
        start = recording_start(world, spec)
        assert start > 2.0 and world.person_distance(0) > 3.0
        while world.t < start - 1e-9:
            world.step()
        assert world.keypoints_3d(0) == pytest.approx(standing, abs=1e-3)   # the recording's first frame, in place
        assert recording_start(world, replace(spec, walk_in=False)) == 0.0


# --- the conditions table ------------------------------------------------------------------------------


def test_the_conditions_table_has_a_row_per_condition_and_says_what_each_tests():
    from scenarios.conditions.__main__ import HEADER, conditions_markdown, default_scenarios, summary_row
    from scenarios.metrics import score_trial, summarize

    assert default_scenarios()[0] == "paper" and set(default_scenarios()) == set(shipped_scenarios())
    records = [score_trial(trial=k, participant="live01", gesture=g, take=0, distance_m=2.2, facing=0.0,
                           stroke=(1.0, 2.0), windows=[], actions=[(1.5, a)] if a else [], first_action_completed=True,
                           min_distance_m=d, contacts=0, dropped_frames=0, duration_s=5.0, sensing="rendered")
               for k, (g, a, d) in enumerate([("wave", Behavior.WAVE_BACK, 2.2), ("stop", None, 2.0)])]
    row = summary_row("crowd", summarize(records))
    assert len(row) == len(HEADER) and row[:2] == ["crowd", "2"]
    assert row[3] == "50.0% (1/2)" and row[5] == "0.50 s" and row[6] == "2.00 m"
    done = [{"name": "crowd", "source": "scenarios/conditions/crowd.toml", "summary": load_scenario("crowd").summary,
             "run": "runs/x/crowd-1", "wall_time_s": 12.0, "row": row}]
    text = conditions_markdown(done, ["faults"], "python -m scenarios.conditions", "a machine")
    assert "| crowd | 2 |" in text and "three other people stand idle" in text and "Not run yet: faults." in text
