"""scenarios.latency: per-module times from the robot's loop, with the robot holding its position."""

from __future__ import annotations

import numpy as np

from scenarios.latency import MODULES, DecideOnly, format_table3, make_latency_loop, measure, summarize_latency
from sg.core.types import Behavior, Command
from sg.runtime.loop import GreeterLoop


class _AlwaysApproach:
    def __init__(self):
        self.calls = 0
        self.resets = 0

    def decide(self, obs, now):
        self.calls += 1
        return Command(Behavior.APPROACH, now, 1, 2.0)

    def reset(self):
        self.resets += 1


def test_decide_only_runs_the_policy_and_sends_nothing():
    inner = _AlwaysApproach()
    policy = DecideOnly(inner)
    assert policy.decide(None, 0.0) is None and inner.calls == 1
    policy.reset()
    assert inner.resets == 1


def test_measure_times_every_module_of_the_loop_steps(scripted, monkeypatch):
    steps = []
    step = GreeterLoop.step
    monkeypatch.setattr(GreeterLoop, "step", lambda self: steps.append(1) or step(self))
    closed = make_latency_loop(scripted(lambda t, track: ("salute", 0.95)), sensing="ground-truth")
    decided = []
    inner = closed.loop.policy.policy
    decide = inner.decide
    monkeypatch.setattr(inner, "decide", lambda obs, now: decided.append(decide(obs, now)) or decided[-1])
    try:
        times = measure(closed, n_people=1, frames=30, warmup=5, seed=0)
        state = closed.world.robot.state()
    finally:
        closed.close()
    assert len(steps) == 35
    for m in MODULES:
        assert times[m].shape == (30,) and np.all(np.isfinite(times[m])) and np.all(times[m] >= 0), m
    assert times["render"].min() > 0 and times["controller"].min() > 0
    assert times["classified"].sum() >= 2 and times["tracks"].mean() == 1.0
    # The policy decided to salute (an approach), yet the command was dropped: the robot never moved.
    assert any(c is not None and c.behavior is Behavior.SALUTE for c in decided)
    assert state.behavior is Behavior.NONE and state.base_xy == (0.0, 0.0)
    summary = summarize_latency(times)
    assert summary["frames"] == 30 and summary["recognition_classifying"]["frames"] >= 2
    assert summary["recognition_classifying"]["max_windows"] == 1   # one person: one window per classification
    table = format_table3({1: summary}, "test machine")
    assert "Head-camera render" in table and "Total without render" in table


def test_latency_loop_renders_the_avatar_it_is_given(scripted):
    closed = make_latency_loop(scripted(lambda t, track: ("idle", 0.5)), sensing="ground-truth", avatar="mesh")
    try:
        assert closed.world.config.sensing == "ground-truth"
        assert closed.world.model.nskin > 0          # the skinned people are in the scene the camera renders
    finally:
        closed.close()
