"""SimRobot in the world: approach limits and social distance, halt, arm motions within joint limits."""

from __future__ import annotations

import numpy as np
import pytest

from sg.robot import approach_stop_distance
from sg.types import Behavior, Command
from sim.g1 import ARM_MOTIONS, JOINT_NAMES
from sim.world import PersonSpec, World, WorldConfig


@pytest.fixture(scope="module")
def world():
    w = World(WorldConfig(), seed=0)
    yield w
    w.close()


def _still(recording_factory, seconds: float):
    return recording_factory(n=int(seconds * 30))


def _run(world, seconds: float) -> tuple[float, float]:
    """Step; return (min distance to anyone, max base speed)."""
    closest, fastest = np.inf, 0.0
    for _ in range(int(seconds * 30)):
        world.step()
        closest = min(closest, world.min_person_distance())
        fastest = max(fastest, world.robot.state().base_speed)
    return closest, fastest


@pytest.mark.parametrize("stop_at", [1.3, 1.0, 0.4])
def test_approach_stops_at_the_commanded_distance_never_closer_than_1m(world, recording_factory, stop_at):
    world.reset([PersonSpec(_still(recording_factory, 10), 3.0, 0.3)])
    world.robot.execute(Command(Behavior.APPROACH, 0.0, None, target_distance=3.0, stop_at=stop_at))
    closest, fastest = _run(world, 8.0)
    final = world.person_distance(0)
    assert final == pytest.approx(approach_stop_distance(stop_at), abs=0.02)
    assert closest >= 1.0
    assert fastest <= world.robot.config.max_speed + 1e-9
    assert not world.robot.state().moving and not world.robot.state().busy
    # The physical pelvis followed the kinematic support.
    assert np.linalg.norm(world.base_xy() - np.asarray(world.robot.state().base_xy)) < 0.02


def test_acceleration_is_limited(world, recording_factory):
    world.reset([PersonSpec(_still(recording_factory, 4), 3.5, 0.0)])
    world.robot.execute(Command(Behavior.APPROACH, 0.0, None, 3.5, 1.0))
    speeds = []
    for _ in range(30):
        world.step()
        speeds.append(world.robot.state().base_speed)
    assert np.max(np.diff([0.0] + speeds)) <= world.robot.config.max_accel / 30 + 1e-9


def test_halt_stops_the_base_at_once(world, recording_factory):
    world.reset([PersonSpec(_still(recording_factory, 6), 3.5, 0.0)])
    world.robot.execute(Command(Behavior.APPROACH, 0.0, None, 3.5, 1.0))
    _run(world, 2.0)
    assert world.robot.state().moving
    where = world.robot.state().base_xy
    world.robot.execute(Command(Behavior.HALT, world.t))
    world.step()
    assert world.robot.state().base_speed == 0.0
    assert world.robot.state().base_xy == where
    _run(world, 1.0)
    assert world.robot.state().base_xy == where


def test_social_distance_holds_for_a_bystander_in_the_way(world, recording_factory):
    rec = _still(recording_factory, 10)
    world.reset([PersonSpec(rec, 3.5, 0.0), PersonSpec(rec, 1.8, 0.05)])  # someone stands in the path
    world.robot.execute(Command(Behavior.APPROACH, 0.0, None, 3.5, 1.0))
    world.robot._target = 0  # the far person, whatever the heading rule picks
    closest, _ = _run(world, 8.0)
    assert closest >= 1.0
    assert world.person_distance(1) >= 1.0


@pytest.mark.parametrize("behavior", [Behavior.WAVE_BACK, Behavior.SALUTE, Behavior.ACKNOWLEDGE])
def test_arm_motions_move_the_right_arm_within_joint_limits(world, recording_factory, behavior):
    # Salute and acknowledgment approach first: the person already stands at the social distance.
    world.reset([PersonSpec(_still(recording_factory, 6), 1.0, 0.0)])
    world.robot.execute(Command(behavior, 0.0, None, 1.0, 1.0))
    m, d = world.model, world.data
    adr = world._qadr
    lo, hi = m.jnt_range[[m.joint(n).id for n in JOINT_NAMES]].T
    rest = d.qpos[adr].copy()
    largest = 0.0
    for _ in range(int(ARM_MOTIONS[behavior].duration * 30) + 30):
        world.step()
        q = d.qpos[adr]
        assert np.all(q >= lo - 0.02) and np.all(q <= hi + 0.02)
        largest = max(largest, float(np.max(np.abs(q[22:29] - rest[22:29]))))
        assert world.robot.state().base_speed == 0.0
    assert largest > 0.5  # the right arm really moved (through its actuators)
    assert not world.robot.state().busy
    np.testing.assert_allclose(d.qpos[adr][22:29], rest[22:29], atol=0.05)  # and came back to rest


def test_handshake_approaches_then_shakes(world, recording_factory):
    world.reset([PersonSpec(_still(recording_factory, 12), 2.5, 0.0)])
    world.robot.execute(Command(Behavior.HANDSHAKE, 0.0, None, 2.5, 1.0))
    elbow = world.model.joint("right_elbow_joint").id
    adr = world.model.jnt_qposadr[elbow]
    moving_elbow = []
    for _ in range(int(9 * 30)):
        world.step()
        moving_elbow.append((world.robot.state().moving, world.data.qpos[adr]))
    arrived = [k for k, (mv, _) in enumerate(moving_elbow) if not mv and k > 5][0]
    assert world.person_distance(0) == pytest.approx(approach_stop_distance(1.0), abs=0.02)
    after = np.array([q for _, q in moving_elbow[arrived:]])
    assert after.min() < 0.7 and np.ptp(after) > 0.5
