"""The robot link under faults, over the DDS bridge on loopback (issue 16, item 4).

The simulated G1 runs on the wall clock (``DdsBridge.serve`` in a thread), as the robot's own
services do; the robot side is the real backend (``G1Robot`` over ``UnitreeSdkLink``, its control
thread at 50 Hz, as on hardware) or ``python -m sg.hardware.deploy`` as a separate process. Faults:

- latency and loss on SetVelocity (Move and StopMove), played by the bridge (``LinkFaults``):
  a delayed request lands late and its reply comes later again; a lost one is never applied and
  never answered, so the caller's RPC times out as on a lossy link;
- a silent publisher: the robot-side program stops sending mid-approach without closing
  (in process: its control loop deadlocks; across processes: SIGSTOP, a hung process);
- SIGTERM and SIGINT to the deploy process while the base walks.

The bound: once the last command reached the simulated G1, the base stands still within
``STOP_BOUND_S`` = Move lease (0.5 s) + braking from the top approach speed (0.3 m/s at
2 m/s^2: 0.15 s) + 2 world steps (10 ms each: a request is stamped with the last step's time,
and a lapsed lease is seen at the next step) = 0.67 s; after a StopMove that reached it, within
braking + 2 steps = 0.17 s. Times are world times of the bridge, which keeps pace with the wall
clock. Each case prints one ``fault-trial`` / ``deploy-signal`` line (``pytest -s``) with its numbers.

Needs cyclonedds and unitree_sdk2py; the PyPI wheel unitree-sdk2 1.0.1 imports a ``b2`` package
it does not ship, so this process and the deploy subprocess (through a ``sitecustomize`` on its
PYTHONPATH) stub that one module (test-only workaround, as in ``test_dds_bridge.py``).
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
import types
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("cyclonedds")
if "unitree_sdk2py.b2" not in sys.modules:
    sys.modules["unitree_sdk2py.b2"] = types.ModuleType("unitree_sdk2py.b2")
pytest.importorskip("unitree_sdk2py.core.channel", exc_type=ImportError)

from sg.core.types import Behavior, Command  # noqa: E402
from sg.hardware.g1 import G1Robot, G1RobotConfig  # noqa: E402
from sg.hardware.g1_link import UnitreeSdkLink  # noqa: E402
from sim.dds_bridge import DdsBridge, DdsBridgeConfig, LinkFaults  # noqa: E402
from sim.robot import SimLinkConfig  # noqa: E402
from sim.world import World, WorldConfig  # noqa: E402

# The same per-process domain as test_dds_bridge.py: one DDS domain per process, never shared between runs.
CONFIG = DdsBridgeConfig(domain_id=100 + os.getpid() % 100, interface="lo")
REPO = Path(__file__).resolve().parents[2]

ROBOT = G1RobotConfig()
FPS = 100.0
STEP_S = 1.0 / FPS
LEASE_S = ROBOT.move_lease_s
BRAKE_S = ROBOT.max_forward_speed / SimLinkConfig().max_decel
STOP_BOUND_S = LEASE_S + BRAKE_S + 2 * STEP_S           # last command received -> base still
STOPMOVE_BOUND_S = BRAKE_S + 2 * STEP_S                  # StopMove received -> base still
PERSON_M = 5.0                                           # far enough that no approach ends during a trial


def _is_stop(args) -> bool:
    """A SetVelocity of zeros: what StopMove is on the G1."""
    return all(v == 0.0 for v in args[:3])


# --- the simulated G1 on the wall clock -------------------------------------------------------------


class Rig:
    """One world and its bridge; ``serving`` runs the world in real time and records the base's speed."""

    def __init__(self):
        self.world = World(WorldConfig(sensing="ground-truth", width=64, height=48, fps=FPS, robot_dynamics=False), seed=0)
        self.bridge = DdsBridge(self.world, self.world.link, CONFIG)
        self._links: dict[float, UnitreeSdkLink] = {}

    def link(self, rpc_timeout_s: float) -> UnitreeSdkLink:
        """A robot-side SDK link in this process (one per RPC timeout, kept for the module)."""
        if rpc_timeout_s not in self._links:
            link = UnitreeSdkLink(CONFIG.domain_id, CONFIG.interface, rpc_timeout_s=rpc_timeout_s)
            deadline = time.monotonic() + 10.0
            while link.stop_move() != 0:  # DDS discovery takes a moment
                assert time.monotonic() < deadline, "the bridge's sport service never answered over DDS"
                time.sleep(0.05)
            self._links[rpc_timeout_s] = link
        return self._links[rpc_timeout_s]

    @contextmanager
    def serving(self, faults: LinkFaults = LinkFaults()):
        """A fresh episode served in real time with ``faults`` on the wire; yields the recorder."""
        self.bridge.set_faults(LinkFaults())
        self.world.reset([])
        rec = Recorder(self.world)
        stop = threading.Event()
        thread = threading.Thread(target=self.bridge.serve, kwargs={"stop": stop, "on_step": rec.on_step},
                                  name="test.bridge", daemon=True)
        self.bridge.set_faults(faults)
        thread.start()
        try:
            yield rec
        finally:
            self.bridge.set_faults(LinkFaults())
            time.sleep(2 * faults.latency_s)   # let what is still on the wire land in this episode
            stop.set()
            thread.join(timeout=5.0)
            assert not thread.is_alive(), "the bridge's world loop did not stop"

    def close(self) -> None:
        for link in self._links.values():
            link.close()
        self.bridge.close()
        self.world.close()


class Recorder:
    """(world time, wall time, base speed) after every world step."""

    def __init__(self, world):
        self.world = world
        self.rows: list[tuple[float, float, float]] = []

    def on_step(self) -> None:
        self.rows.append((float(self.world.t), time.monotonic(), self.world.link.speed))

    def wait(self, predicate, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(0.01)
        return predicate()

    def moving(self, speed: float = 0.1) -> bool:
        return self.world.link.speed > speed

    def still_for(self, seconds: float) -> bool:
        """The base has stood still for the last ``seconds`` of world time."""
        rows = self.rows[-int(round(seconds * FPS)) - 1:]
        return len(rows) > seconds * FPS and all(r[2] == 0.0 for r in rows)


@dataclass
class StopReport:
    """How the base came to a stand after an event at ``t_event`` (world time)."""

    t_event: float
    t_last: float          # the last SetVelocity the simulated G1 received before it stood still
    last_was_stop: bool    # ... was a StopMove
    t_still: float         # from here on the base's speed is 0
    peak_before: float     # the top base speed before the event
    moves_after: int       # non-zero SetVelocity received after t_still (must be 0)

    @property
    def after_last_s(self) -> float:
        return self.t_still - self.t_last

    @property
    def after_event_s(self) -> float:
        return self.t_still - self.t_event

    def line(self) -> str:
        last = "StopMove" if self.last_was_stop else "Move"
        return (f"last command ({last}) -> still {self.after_last_s:.3f} s, event -> still {self.after_event_s:.3f} s, "
                f"peak {self.peak_before:.2f} m/s")


def stop_report(rec: Recorder, requests, t_event: float) -> StopReport:
    """Where the base stood still for good after ``t_event``, and the last command received before that."""
    rows = np.array(rec.rows)
    moving = np.flatnonzero(rows[:, 2] > 0.0)
    assert rows[-1, 2] == 0.0, f"the base still moves at the end ({rows[-1, 2]:.2f} m/s)"
    t_still = float(rows[moving[-1] + 1, 0]) if moving.size else float(rows[0, 0])
    moves = [(t, args) for t, kind, args in requests if kind == "move"]
    before = [(t, args) for t, args in moves if t <= t_still]
    assert before, "the simulated G1 received no SetVelocity"
    t_last, last_args = before[-1]
    peak = float(rows[rows[:, 0] <= t_event][:, 2].max(initial=0.0))
    # a Move followed by a StopMove within the same world step never drove the base (the step sees the last one)
    after = sum(1 for k, (t, args) in enumerate(moves)
                if t > t_still and not _is_stop(args) and not any(_is_stop(a) and u == t for u, a in moves[k + 1:]))
    return StopReport(t_event, float(t_last), _is_stop(last_args), t_still, peak, after)


def check_stop(report: StopReport) -> None:
    """The lease bound (or the StopMove bound), and nothing moved the base again."""
    bound = STOPMOVE_BOUND_S if report.last_was_stop else STOP_BOUND_S
    assert report.after_last_s <= bound + 1e-6, f"the base stood still {report.after_last_s:.3f} s after its last command (> {bound:.2f} s)"
    assert report.moves_after == 0


@pytest.fixture(scope="module")
def rig():
    r = Rig()
    yield r
    r.close()


# --- in process: G1Robot's own 50 Hz thread drives the bridge through UnitreeSdkLink ----------------------------


class _Shared:
    """The module's robot-side link under one G1Robot at a time: close() leaves it open for the next trial."""

    def __init__(self, link):
        self._link = link

    def __getattr__(self, name):
        return getattr(self._link, name)

    def close(self) -> None:
        pass


class Perception(threading.Thread):
    """30 Hz perception: a person straight ahead at PERSON_M minus the distance the base walked, a fresh prediction each frame."""

    def __init__(self, robot: G1Robot, world):
        super().__init__(name="test.perception", daemon=True)
        self.robot, self.world = robot, world
        self.running = True

    def run(self) -> None:
        box = np.array([280, 100, 360, 400], np.float32)  # centred: bearing 0
        while self.running:
            now = time.monotonic()
            person = types.SimpleNamespace(track_id=1, distance=PERSON_M - float(self.world.link.xy[0]), xyxy=box,
                                           last_seen=now)
            self.robot.observe(now, [person], fresh_prediction=True)
            time.sleep(1 / 30)


def run_trial(rig: Rig, faults: LinkFaults, end: str, rpc_timeout_s: float = 0.2, walk_s: float = 1.5,
              after_s: float = 1.5) -> tuple[StopReport, dict]:
    """Approach under ``faults``; after ``walk_s`` end it by ``end``: "halt" (HALT: StopMove) or "freeze" (the
    robot-side program deadlocks: its control loop and perception stop, nothing is closed, nothing sent)."""
    link = rig.link(rpc_timeout_s)
    world = rig.world
    with rig.serving(faults) as rec:
        robot = G1Robot(_Shared(link), ROBOT, clock=time.monotonic)
        perception = Perception(robot, world)
        frozen = False
        try:
            perception.start()
            robot.start()
            time.sleep(0.1)
            robot.execute(Command(Behavior.APPROACH, time.monotonic(), track_id=1, target_distance=PERSON_M, reason="test"))
            time.sleep(walk_s)
            if end == "halt":
                t_event = float(world.t)
                robot.execute(Command(Behavior.HALT, time.monotonic(), reason="test"))
            elif end == "freeze":
                robot._lock.acquire()   # a deadlock: G1Robot's control thread and the perception feed block on it
                frozen = True
                t_event = float(world.t)
            else:
                raise ValueError(end)
            rec.wait(lambda: float(world.t) > t_event + after_s, after_s + 5.0)
            requests = list(world.link.requests)
            report = stop_report(rec, requests, t_event)
            lost = list(rig.bridge.lost)
            events = list(robot.events)
        finally:
            perception.running = False
            if frozen:
                robot._lock.release()
            rig.bridge.set_faults(LinkFaults())
            robot.close()
            perception.join(timeout=2.0)
    sent = [a for t, k, a in requests if k == "move" and t <= t_event and not _is_stop(a)]
    stats = {"received_moves": len(sent), "lost": len(lost),
             "watchdog": sum(1 for _, e in events if e.startswith("watchdog")),
             "lease_s": sorted({a[3] for a in sent})}
    return report, stats


def _print_trial(name: str, report: StopReport, stats: dict) -> None:
    print(f"\nfault-trial {name}: {report.line()}; {stats['received_moves']} Moves received before the event, "
          f"{stats['lost']} SetVelocity lost, watchdog halts {stats['watchdog']}")


def _check_trial(report: StopReport, stats: dict) -> None:
    assert report.peak_before > 0.1, f"the approach never got going under the fault (peak {report.peak_before:.2f} m/s)"
    assert stats["lease_s"] == [LEASE_S]   # every Move carried the backend's lease, and the bridge passed it on
    check_stop(report)


FAST_TRIALS = {
    "latency-150ms-freeze": (LinkFaults(latency_s=0.15), "freeze"),
    "loss-30pct-halt": (LinkFaults(loss=0.3, seed=3), "halt"),
    "silent-publisher": (LinkFaults(), "freeze"),
}


@pytest.mark.parametrize("name", list(FAST_TRIALS))
def test_the_base_stops_within_its_lease_under_faults(rig, name):
    """Reduced: one trial per fault, about 3 s each."""
    faults, end = FAST_TRIALS[name]
    report, stats = run_trial(rig, faults, end)
    _print_trial(name, report, stats)
    _check_trial(report, stats)
    if end == "freeze":
        assert not report.last_was_stop                      # nothing stopped it but the lease
        assert report.after_last_s >= LEASE_S                # ... which the simulated G1 honoured in full
        assert report.t_last >= report.t_event - 0.1 and report.t_last <= report.t_event + 2 * faults.latency_s + 0.3


def test_latency_delays_a_command_but_keeps_its_lease(rig):
    """One Move over a 200 ms wire: the caller waits the round trip, the G1 applies it 200 ms late, for its full lease."""
    link = rig.link(1.0)
    with rig.serving(LinkFaults(latency_s=0.2)) as rec:
        t0, w0 = float(rig.world.t), time.monotonic()
        code = link.move(0.3, 0.0, 0.0, LEASE_S)
        waited = time.monotonic() - w0
        assert rec.wait(lambda: not rec.moving(0.0) and float(rig.world.t) > t0 + 1.2, 5.0)
        report = stop_report(rec, list(rig.world.link.requests), t0)
    assert code == 0 and 0.38 <= waited <= 0.8                               # 2 x 200 ms round trip (and some)
    assert 0.1 <= report.t_last - t0 <= 0.35   # landed 200 ms after it was sent (world time lags a loaded machine's clock)
    assert LEASE_S <= report.after_last_s <= STOP_BOUND_S


def test_a_lost_command_is_never_applied_and_times_out(rig):
    link = rig.link(0.2)
    with rig.serving(LinkFaults(loss=1.0)) as rec:
        w0 = time.monotonic()
        code = link.move(0.3, 0.0, 0.0, LEASE_S)
        waited = time.monotonic() - w0
        time.sleep(0.2)
        requests, lost = list(rig.world.link.requests), list(rig.bridge.lost)
    assert code == 3104 and waited >= 0.19                                   # the caller's own RPC timeout
    assert [k for _, k, _ in requests] == [] and len(lost) == 1
    assert max(r[2] for r in rec.rows) == 0.0


def test_link_faults_validate():
    with pytest.raises(ValueError, match="loss"):
        LinkFaults(loss=1.5)
    with pytest.raises(ValueError, match="latency_s"):
        LinkFaults(latency_s=-0.1)


SLOW_TRIALS = {
    **{f"latency-{int(ms)}ms-{end}": (LinkFaults(latency_s=ms / 1000), end, 0.2)
       for ms in (50, 150, 300) for end in ("halt", "freeze")},
    **{f"loss-{int(p * 100)}pct-{end}-seed{seed}": (LinkFaults(loss=p, seed=seed), end, 0.2)
       for p in (0.1, 0.3, 0.5) for end in ("halt", "freeze") for seed in (1, 2)},
    **{f"silent-publisher-{k}": (LinkFaults(), "freeze", 0.2) for k in range(2)},
    **{f"latency-150ms-loss-30pct-{end}": (LinkFaults(latency_s=0.15, loss=0.3, seed=5), end, 0.2) for end in ("halt", "freeze")},
}


@pytest.mark.stress
@pytest.mark.parametrize("name", list(SLOW_TRIALS))
def test_the_base_stops_within_its_lease_under_fault_sweeps(rig, name):
    faults, end, rpc_timeout_s = SLOW_TRIALS[name]
    report, stats = run_trial(rig, faults, end, rpc_timeout_s=rpc_timeout_s, walk_s=2.0)
    _print_trial(name, report, stats)
    _check_trial(report, stats)


@pytest.mark.stress
@pytest.mark.parametrize("end", ["halt", "freeze"])
def test_with_the_1s_rpc_timeout_a_lost_move_stalls_the_backend(rig, end):
    """deploy's own RPC timeout (over_dds' default, 1 s) on a lossy wire: a lost Move holds G1Robot's lock for 1 s,
    longer than the lease and the watchdog, so the base coasts to a stop and the stalled perception feed trips
    the watchdog (a HALT). Safe, if not graceful: the base still stops within its lease of the last command."""
    report, stats = run_trial(rig, LinkFaults(loss=0.3, seed=7), end, rpc_timeout_s=1.0, walk_s=2.0)
    _print_trial(f"loss-30pct-{end}-rpc1s", report, stats)
    assert stats["watchdog"] >= 1 or report.peak_before > 0.1
    check_stop(report)


# --- across processes: python -m sg.hardware.deploy over DDS, hung, and signalled ------------------------------



class Deploy:
    """``python -m sg.hardware.deploy`` on the bridge's domain and loopback, replaying the session video."""

    def __init__(self, inputs: dict, tmp_path: Path):
        self.out = tmp_path / "runs"
        self.log_path = tmp_path / "deploy.log"
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([str(inputs["site"]), str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
        cmd = [sys.executable, "-m", "sg.hardware.deploy", "--camera", str(inputs["video"]),
               "--det-model", str(inputs["yolo"]), "--pose-model", str(inputs["rtmw"]),
               "--checkpoint", str(inputs["checkpoint"]), "--out", str(self.out),
               "--domain", str(CONFIG.domain_id), "--interface", CONFIG.interface,
               "--no-progress", "--cpu", "--threads", "1"]
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=self._log, stderr=subprocess.STDOUT,
                                     start_new_session=True)

    def log(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def tail(self, n: int = 40) -> str:
        lines = [ln for ln in self.log().splitlines() if "CMC" not in ln]
        return "\n".join(lines[-n:])

    def signal(self, sig: int) -> None:
        self.proc.send_signal(sig)

    def wait(self, timeout_s: float) -> int:
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"deploy did not exit within {timeout_s} s of the signal:\n{self.tail()}") from None

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
            self.proc.kill()
            self.proc.wait(timeout=10)
        self._log.close()


@contextmanager
def deploying(inputs: dict, tmp_path: Path):
    d = Deploy(inputs, tmp_path)
    try:
        yield d
    finally:
        d.close()


def _wait_walking(rec: Recorder, deploy: Deploy, timeout_s: float = 90.0) -> None:
    """Until the base walks at approach speed (deploy starts up, sees the person, approaches)."""
    ok = rec.wait(lambda: rec.moving(0.2) or deploy.proc.poll() is not None, timeout_s)
    assert ok and deploy.proc.poll() is None, f"deploy never walked the simulated G1 (rc {deploy.proc.poll()}):\n{deploy.tail()}"


def _check_signal_stop(rig: Rig, rec: Recorder, deploy: Deploy, sig: int, t_sig: float) -> tuple[StopReport, float]:
    """After ``sig`` at world time ``t_sig``: the process exits 0, its StopMove reached the G1, the base stands
    still, and the run folder is complete. Returns the stop report and signal -> StopMove received."""
    rc = deploy.wait(30.0)
    assert rec.wait(lambda: rec.still_for(0.3), 3.0)
    requests = list(rig.world.link.requests)
    log = deploy.log()
    assert rc == 0, f"deploy exited {rc} after {signal.Signals(sig).name}:\n{deploy.tail()}"
    stops = [t for t, k, a in requests if k == "move" and _is_stop(a) and t >= t_sig]
    assert stops, f"no StopMove reached the simulated G1 after {signal.Signals(sig).name}:\n{deploy.tail()}"
    report = stop_report(rec, requests, t_sig)
    check_stop(report)
    if report.t_still > t_sig:   # it walked at the signal (a loaded machine can stall deploy past a lease before it)
        assert report.last_was_stop and report.t_last >= t_sig   # and came to a stand by the StopMove, not by the lease
    assert "interrupted: stopping the robot" in log
    (folder,) = list(deploy.out.iterdir())
    for name in ("config.json", "commands.csv", "frames.csv", "summary.json", "report.md"):
        assert (folder / name).is_file(), name
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["dry_run"] is False and summary["frames"] > 16
    with open(folder / "commands.csv") as f:
        assert [r["behavior"] for r in csv.DictReader(f)][:1] == ["approach"]
    return report, stops[0] - t_sig


def _hang(rig: Rig, rec: Recorder, deploy: Deploy, resume: bool = True) -> StopReport:
    """SIGSTOP mid-approach (the process hangs, closes nothing): the base stops by its lease; then SIGCONT."""
    time.sleep(0.3)   # up to approach speed
    deploy.signal(signal.SIGSTOP)
    t_hang = float(rig.world.t)
    assert rec.wait(lambda: rec.still_for(0.5), 5.0), "the base kept walking while the robot-side process hung"
    report = stop_report(rec, list(rig.world.link.requests), t_hang)
    if resume:
        deploy.signal(signal.SIGCONT)
    assert not report.last_was_stop
    check_stop(report)
    assert report.after_last_s >= LEASE_S
    return report


def test_deploy_over_dds_hung_then_sigterm(rig, walking_deploy_inputs, tmp_path):
    """Reduced: one deploy process: hung mid-approach (SIGSTOP) -> the lease stops the base; resumed (SIGCONT) ->
    it walks again; SIGTERM -> StopMove reaches the G1, the base stops, the run folder is written."""
    w0 = time.monotonic()
    with rig.serving() as rec, deploying(walking_deploy_inputs, tmp_path) as deploy:
        _wait_walking(rec, deploy)
        t_walk = time.monotonic() - w0
        hang = _hang(rig, rec, deploy)
        _wait_walking(rec, deploy, 10.0)
        t_sig = float(rig.world.t)
        deploy.signal(signal.SIGTERM)
        report, to_stopmove = _check_signal_stop(rig, rec, deploy, signal.SIGTERM, t_sig)
    print(f"\ndeploy-signal hang (SIGSTOP): {hang.line()}")
    print(f"deploy-signal SIGTERM: signal -> StopMove received {to_stopmove:.3f} s, {report.line()}; "
          f"deploy walked after {t_walk:.1f} s, whole run {time.monotonic() - w0:.1f} s")


def test_deploy_over_dds_sigint_sends_stopmove(rig, walking_deploy_inputs, tmp_path):
    """Reduced: Ctrl-C (SIGINT) while the base walks -> StopMove reaches the G1, the base stops, the run folder is written."""
    w0 = time.monotonic()
    with rig.serving() as rec, deploying(walking_deploy_inputs, tmp_path) as deploy:
        _wait_walking(rec, deploy)
        time.sleep(0.3)
        _wait_walking(rec, deploy, 10.0)
        t_sig = float(rig.world.t)
        deploy.signal(signal.SIGINT)
        report, to_stopmove = _check_signal_stop(rig, rec, deploy, signal.SIGINT, t_sig)
    print(f"\ndeploy-signal SIGINT: signal -> StopMove received {to_stopmove:.3f} s, {report.line()}; "
          f"whole run {time.monotonic() - w0:.1f} s")


def test_deploy_over_a_dead_wire_exits_on_sigint_and_tries_stopmove(rig, walking_deploy_inputs, tmp_path):
    """Reduced: the wire dies mid-approach (everything lost): the lease stops the base; deploy now spends its time
    waiting for RPC replies, where unitree_sdk2py's future swallows the KeyboardInterrupt; Ctrl-C must still end
    the run, with StopMove and its retry sent (and lost) and the run folder written."""
    w0 = time.monotonic()
    with rig.serving() as rec, deploying(walking_deploy_inputs, tmp_path) as deploy:
        _wait_walking(rec, deploy)
        time.sleep(0.3)
        t_dead = float(rig.world.t)
        rig.bridge.set_faults(LinkFaults(loss=1.0))
        assert rec.wait(lambda: rec.still_for(0.3), 3.0), "the base kept walking on a dead wire"
        dead = stop_report(rec, list(rig.world.link.requests), t_dead)
        time.sleep(0.5)
        t_sig = float(rig.world.t)
        w_sig = time.monotonic()
        deploy.signal(signal.SIGINT)
        rc = deploy.wait(20.0)
        w_exit = time.monotonic() - w_sig
        lost = list(rig.bridge.lost)
    print(f"\ndeploy-signal dead wire: {dead.line()}; SIGINT -> exit {w_exit:.1f} s, whole run {time.monotonic() - w0:.1f} s")
    assert not dead.last_was_stop
    check_stop(dead)
    assert rc == 0, deploy.tail()
    assert "interrupted: stopping the robot" in deploy.log()
    assert len([t for t, a in lost if t >= t_sig and _is_stop(a)]) == 2       # StopMove and its one retry
    assert not [t for t, a in lost if t >= t_sig + 0.1 and not _is_stop(a)]    # no Move after the signal
    (folder,) = list(deploy.out.iterdir())
    assert (folder / "summary.json").is_file() and (folder / "commands.csv").is_file()


@pytest.mark.stress
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
@pytest.mark.parametrize("faults", [LinkFaults(latency_s=0.15), LinkFaults(latency_s=0.3), LinkFaults(loss=0.3, seed=11),
                                    LinkFaults(loss=0.5, seed=12)],
                         ids=["latency-150ms", "latency-300ms", "loss-30pct", "loss-50pct"])
def test_deploy_over_a_faulty_wire_stops_on_signal(rig, walking_deploy_inputs, tmp_path, sig, faults):
    """The wire turns slow or lossy mid-approach, then a signal: StopMove lands (late, or after its retry), or
    both are lost and the lease stops the base; deploy exits and writes its run."""
    with rig.serving() as rec, deploying(walking_deploy_inputs, tmp_path) as deploy:
        _wait_walking(rec, deploy)
        rig.bridge.set_faults(faults)
        time.sleep(1.0)
        t_sig = float(rig.world.t)
        w_sig = time.monotonic()
        deploy.signal(sig)
        rc = deploy.wait(30.0)
        w_exit = time.monotonic() - w_sig
        assert rec.wait(lambda: rec.still_for(0.3), 3.0)
        requests, lost = list(rig.world.link.requests), list(rig.bridge.lost)
    assert rc == 0, deploy.tail()
    report = stop_report(rec, requests, t_sig)
    check_stop(report)
    received = [t for t, k, a in requests if k == "move" and _is_stop(a) and t >= t_sig]
    lost_stops = [t for t, a in lost if t >= t_sig and _is_stop(a)]
    print(f"\ndeploy-signal {signal.Signals(sig).name} over {faults}: {report.line()}; StopMoves after the signal: "
          f"{len(received)} received ({received[0] - t_sig if received else float('nan'):.3f} s after it), "
          f"{len(lost_stops)} lost; exit {w_exit:.1f} s after the signal")
    assert received or len(lost_stops) >= 2   # StopMove landed, or it and its retry were both lost
    assert "interrupted: stopping the robot" in deploy.log()
    (folder,) = list(deploy.out.iterdir())
    assert (folder / "summary.json").is_file()


@pytest.mark.stress
def test_deploy_killed_while_hung_leaves_the_base_stopped(rig, walking_deploy_inputs, tmp_path):
    """SIGSTOP, then SIGKILL: the process dies without ever closing; the lease stopped the base and nothing moves it."""
    with rig.serving() as rec, deploying(walking_deploy_inputs, tmp_path) as deploy:
        _wait_walking(rec, deploy)
        hang = _hang(rig, rec, deploy, resume=False)
        deploy.signal(signal.SIGKILL)
        assert deploy.wait(10.0) == -signal.SIGKILL
        t_dead = float(rig.world.t)
        rec.wait(lambda: float(rig.world.t) > t_dead + 1.0, 5.0)
        report = stop_report(rec, list(rig.world.link.requests), hang.t_event)
    print(f"\ndeploy-signal hang then SIGKILL: {hang.line()}")
    check_stop(report)
    assert report.t_still <= t_dead and report.t_still == hang.t_still


@pytest.mark.stress
def test_deploy_over_dds_double_ctrl_c_still_sends_stopmove(rig, walking_deploy_inputs, tmp_path):
    """An impatient operator: Ctrl-C twice, 50 ms apart, while the base walks."""
    with rig.serving() as rec, deploying(walking_deploy_inputs, tmp_path) as deploy:
        _wait_walking(rec, deploy)
        t_sig = float(rig.world.t)
        deploy.signal(signal.SIGINT)
        time.sleep(0.05)
        if deploy.proc.poll() is None:
            deploy.signal(signal.SIGINT)
        deploy.wait(30.0)
        assert rec.wait(lambda: rec.still_for(0.3), 3.0)
        requests = list(rig.world.link.requests)
    stops = [t for t, k, a in requests if k == "move" and _is_stop(a) and t >= t_sig]
    report = stop_report(rec, requests, t_sig)
    print(f"\ndeploy-signal double SIGINT: {report.line()}; StopMoves received {len(stops)}")
    assert stops, deploy.tail()
    check_stop(report)
