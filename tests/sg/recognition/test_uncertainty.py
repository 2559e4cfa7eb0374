"""Eq. 3: range, monotonic in entropy, disagreement and low confidence."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from sg.recognition.uncertainty import UncertaintyWeights, uncertainty


def _softmax(z):
    e = np.exp(z - z.max(-1, keepdims=True))
    return e / e.sum(-1, keepdims=True)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 12), st.floats(0, 1))
def test_u_in_unit_interval(seed, k, conf):
    rng = np.random.default_rng(seed)
    p = [_softmax(rng.normal(0, rng.uniform(0.1, 30), (4, k))) for _ in range(3)]
    u, terms = uncertainty(*p, np.full(4, conf))
    assert np.all((u >= 0) & (u <= 1)) and np.all((terms >= 0) & (terms <= 1))


def test_u_rises_with_each_term():
    sharp = np.array([[0.97, 0.01, 0.01, 0.01]])
    flat = np.full((1, 4), 0.25)
    other = np.array([[0.01, 0.97, 0.01, 0.01]])
    base, _ = uncertainty(sharp, sharp, sharp, np.array([1.0]))
    assert base[0] < 0.1
    assert uncertainty(flat, sharp, sharp, np.array([1.0]))[0][0] > base[0] + 0.4          # entropy
    assert uncertainty(sharp, sharp, other, np.array([1.0]))[0][0] > base[0] + 0.2         # disagreement
    assert uncertainty(sharp, sharp, sharp, np.array([0.0]))[0][0] == pytest.approx(base[0] + 0.2)  # confidence
    worst, terms = uncertainty(flat, sharp, other, np.array([0.0]))
    assert 0.9 < worst[0] <= 1.0 and terms[0, 0] == pytest.approx(1.0)


def test_weights_validated():
    with pytest.raises(ValueError):
        UncertaintyWeights(0.5, 0.5, 0.5)
