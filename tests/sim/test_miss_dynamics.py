"""How long the fitted sensor loses a hand: the chain keeps its rate, the statistics count, the fit recovers known dynamics."""

from __future__ import annotations

import numpy as np
import pytest

from sim.miss_dynamics import HandSeries, fit_miss_dynamics, miss_statistics, simulate
from sim.sensors import FOUND, NOT_STARTED, detection_step, person_rate


def _chains(p, flicker, recovery, n=4000, t=300, seed=0):
    rng = np.random.default_rng(seed)
    state = np.full(n, NOT_STARTED, np.int8)
    found = np.empty((n, t), bool)
    for k in range(t):
        state = detection_step(np.full(n, p), state, rng.random(n), flicker, recovery)
        found[:, k] = state == FOUND
    return found


def _ended_runs(found):
    runs = []
    for row in found[:200]:
        k = 0
        for v in row:
            if not v:
                k += 1
            elif k:
                runs.append(k)
                k = 0
    return np.array(runs)


@pytest.mark.parametrize("p, flicker, recovery", [(0.8, 0.5, 0.05), (0.9, 0.0, 0.2), (0.3, 0.35, 0.5), (0.5, 0.8, 0.1)])
def test_the_chain_finds_the_part_at_its_rate_whatever_its_miss_lengths(p, flicker, recovery):
    found = _chains(p, flicker, recovery)
    assert found[:, 0].mean() == pytest.approx(p, abs=0.03)        # the first frame is drawn stationary too
    assert found.mean() == pytest.approx(p, abs=0.015)


def test_a_miss_is_a_one_frame_flicker_or_a_loss_that_ends_at_the_recovery_rate():
    flickery = _ended_runs(_chains(0.8, 0.6, 0.05))
    assert np.mean(flickery == 1) == pytest.approx(0.6 + 0.4 * 0.05, abs=0.05)
    assert flickery[flickery > 1].mean() == pytest.approx(1 + 1 / 0.05, rel=0.25)   # geometric losses, mean 1/r
    steady = _ended_runs(_chains(0.8, 0.0, 0.25))                                   # older fits: every miss a loss
    assert steady.mean() == pytest.approx(1 / 0.25, rel=0.1)


def test_a_persons_offset_keeps_the_mean_rate_and_spreads_people_apart():
    z = np.random.default_rng(1).normal(size=200_000)
    for p in (0.2, 0.6, 0.95):
        moved = person_rate(np.full(z.shape, p), z, 1.5)
        assert moved.mean() == pytest.approx(p, abs=0.005)
        assert moved.std() > 0.1
    assert np.array_equal(person_rate(np.array([0.37, 1.0, 0.0]), np.array([2.0, -1.0, 1.0]), 0.0), [0.37, 1.0, 0.0])
    assert np.array_equal(person_rate(np.array([1.0, 0.0]), np.array([-3.0, 3.0]), 2.0), [1.0, 0.0])


def test_miss_statistics_count_clips_runs_and_how_the_two_hands_go_together():
    found = np.ones((6, 20), bool)
    found[0] = False                          # clip 0's left hand lost throughout: one run still going at the end
    found[1, [3, 10, 11]] = False             # clip 1's left hand: a flicker and a run of two
    found[3] = False                          # clip 0's right hand lost too
    stats = miss_statistics(found, np.ones((6, 20), bool), np.array([0, 1, 2, 0, 1, 2]))
    assert stats["clip_histogram"].tolist() == pytest.approx([2 / 6, 0, 1 / 6, 0, 3 / 6])
    assert stats["runs"].tolist() == pytest.approx([1 / 6, 1 / 6, 0, 0, 0, 0, 2 / 6])
    assert stats["left_right"] == pytest.approx(np.corrcoef([0.0, 0.85, 1.0], [0.0, 1.0, 1.0])[0, 1])
    assert stats["series"] == 6
    short = miss_statistics(found, np.arange(20)[None].repeat(6, 0) < 10, np.zeros(6, int))   # under 16 frames: none
    assert short["series"] == 0 and np.isnan(short["left_right"])


def test_the_fit_recovers_known_miss_dynamics():
    clips, t = 300, 32
    rate = np.full((2 * clips, t), 0.8)
    base = HandSeries(rate, np.zeros_like(rate, bool), np.ones_like(rate, bool), np.tile(np.arange(clips), 2))
    rng = np.random.default_rng(7)
    draws = {"clip": rng.normal(size=(1, clips)), "own": rng.normal(size=(1, 2 * clips)), "u": rng.random((1, 2 * clips, t))}
    true = {"person_sigma": 1.0, "flicker_share": 0.5, "recovery": 0.05, "person_shared": 1.0}
    found = simulate(base, true, draws)[0]
    grid = {"person_sigma": (0.0, 1.0, 2.0), "flicker_share": (0.0, 0.5), "recovery": (0.05, 0.2),
            "person_shared": (0.0, 1.0)}
    fit = fit_miss_dynamics(HandSeries(rate, found, base.mask, base.clip), seed=3, grid=grid)
    assert {k: fit[k] for k in true} == true
    assert fit["observed"]["series"] == 2 * clips
    older = fit_miss_dynamics(HandSeries(rate, found, base.mask, base.clip), seed=3,
                              grid={**grid, "person_sigma": (0.0,), "flicker_share": (0.0,)})
    assert older["objective"] > 2 * fit["objective"]               # one rate for all and one kind of miss fit worse
