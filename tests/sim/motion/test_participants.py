"""Participants and pools: deterministic from the seed, disjoint pools, plausible people."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from sim.motion.participants import POOL_SIZES, Participant, make_pool


@pytest.fixture(scope="module")
def pools() -> dict[str, list[Participant]]:
    return {name: make_pool(name) for name in POOL_SIZES}


def test_pool_sizes_match_the_protocol(pools):
    assert {name: len(people) for name, people in pools.items()} == {"lab": 10, "adapt": 5, "live": 5, "heldout": 5}
    assert len(make_pool("lab", n=3)) == 3


def test_pools_never_share_a_seed_an_id_or_a_draw(pools):
    everyone = [p for people in pools.values() for p in people]
    assert len({p.seed for p in everyone}) == len(everyone)
    assert len({p.participant_id for p in everyone}) == len(everyone)
    # Every continuous trait is a separate draw: no two people share any of them.
    for trait in ("stature_m", "tempo", "amplitude"):
        values = [getattr(p, trait) for p in everyone]
        assert len(set(values)) == len(values), trait
    sways = [p.micro["sway_m"] for p in everyone]
    assert len(set(sways)) == len(sways)


def test_same_seed_same_participant():
    a = Participant.sample("x", "lab", 1234)
    b = Participant.sample("x", "lab", 1234)
    assert a == b
    assert Participant.sample("x", "lab", 1235) != a


def test_people_are_plausible_and_varied(pools):
    everyone = [p for people in pools.values() for p in people]
    statures = np.array([p.stature_m for p in everyone])
    assert statures.min() >= 1.50 and statures.max() <= 1.95 and statures.std() > 0.05
    for name, people in pools.items():
        assert any(p.handedness == "left" for p in people), name
        assert any(p.handedness == "right" for p in people), name
    assert 0.6 < min(p.tempo for p in everyone) and max(p.tempo for p in everyone) < 1.6
    for p in everyone:
        body = p.body()
        assert 0.15 < body.hand_length < 0.23
        assert body.arm_length == pytest.approx(0.332 * p.stature_m, rel=0.1)
    assert len({p.style["wave"] for p in everyone}) > 1 and len({p.style["phone"] for p in everyone}) > 1


def test_appearance_colours_are_valid_and_meta_is_json(pools):
    for p in pools["lab"]:
        assert set(p.appearance) == {"skin", "shirt", "trousers", "hair"}
        for rgb in p.appearance.values():
            assert len(rgb) == 3 and all(0.0 <= c <= 1.0 for c in rgb)
        json.dumps(p.as_meta())
    shirts = {tuple(p.appearance["shirt"]) for p in pools["lab"]}
    assert len(shirts) == len(pools["lab"])


def test_unknown_pool_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown participant pool 'field'"):
        make_pool("field")
    with pytest.raises(ValueError, match="pool size"):
        make_pool("lab", n=0)


def test_participant_is_frozen():
    p = make_pool("live")[0]
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.seed = 3
