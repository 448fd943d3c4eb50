"""Shaping terms against hand computations; fragments of an episode equal the episode at once."""

import numpy as np
import pytest

from tadpol.errors import TadpolError
from tadpol.rewards.shaping import EpisodeHistory, ShapingSpec, running_variance, velocity_bonus

A = np.array([0.30, 0.32, 0.31, 0.50, 0.10, 0.40, 0.40])
V = np.array([0.0, -0.1, 0.5, -0.7, 1.5, -3.0, 0.25])


def test_off_by_default_is_identity():
    out, _ = ShapingSpec().apply(A)
    np.testing.assert_allclose(out, A, rtol=1e-6)
    assert not ShapingSpec().enabled and ShapingSpec(c1=1.0).enabled


def test_variance_penalty_by_hand():
    c1, c2 = 0.5, 30.0
    out, hist = ShapingSpec(c1=c1, c2=c2).apply(A)
    # Population variance of a_0..a_t, recomputed for every t.
    expected = [A[t] - c1 * np.exp(-c2 * np.var(A[: t + 1])) for t in range(len(A))]
    np.testing.assert_allclose(out, expected, rtol=1e-6)
    assert out[0] == pytest.approx(A[0] - c1)  # Var of one score is 0: the full penalty
    assert hist.count == len(A) and hist.variance == pytest.approx(np.var(A))


def test_variance_warmup_skips_the_first_steps_by_hand():
    c1, c2, warmup = 0.5, 30.0, 3
    out, _ = ShapingSpec(c1=c1, c2=c2, variance_warmup=warmup).apply(A)
    expected = [A[t] - (c1 * np.exp(-c2 * np.var(A[: t + 1])) if t >= warmup else 0.0) for t in range(len(A))]
    np.testing.assert_allclose(out, expected, rtol=1e-6)
    np.testing.assert_allclose(out[:warmup], A[:warmup], rtol=1e-6)  # no penalty at all before it
    # The warm-up counts steps of the episode, not of a fragment: a fragment that starts after
    # step 1 still skips only the episode's steps 1 and 2.
    spec = ShapingSpec(c1=c1, c2=c2, variance_warmup=warmup)
    first, history = spec.apply(A[:1])
    second, _ = spec.apply(A[1:], history=history)
    np.testing.assert_allclose(np.concatenate([first, second]), expected, rtol=1e-6)


def test_velocity_bonus_by_hand():
    np.testing.assert_allclose(velocity_bonus(V), [0.2, 0.2, 0.5, 0.7, 1.0, 1.0, 0.25])
    out, _ = ShapingSpec(velocity_weight=2.0).apply(A, V)
    np.testing.assert_allclose(out, A + 2.0 * np.clip(np.abs(V), 0.2, 1.0), rtol=1e-6)


def test_both_terms_composed():
    spec = ShapingSpec(c1=0.2, c2=5.0, velocity_weight=1.0)
    out, _ = spec.apply(A, V)
    pen = [0.2 * np.exp(-5.0 * np.var(A[: t + 1])) for t in range(len(A))]
    np.testing.assert_allclose(out, A - pen + np.clip(np.abs(V), 0.2, 1.0), rtol=1e-6)


@pytest.mark.parametrize("cut", [1, 3, 6])
def test_fragments_equal_one_shot(cut):
    spec = ShapingSpec(c1=0.7, c2=12.0, velocity_weight=0.5)
    whole, h_whole = spec.apply(A, V)
    first, h = spec.apply(A[:cut], V[:cut])
    second, h2 = spec.apply(A[cut:], V[cut:], history=h)
    np.testing.assert_allclose(np.concatenate([first, second]), whole, rtol=1e-6)
    assert h2.count == h_whole.count and h2.variance == pytest.approx(h_whole.variance)


def test_running_variance_matches_numpy():
    var, _ = running_variance(A)
    np.testing.assert_allclose(var, [np.var(A[: t + 1]) for t in range(len(A))], atol=1e-12)
    assert EpisodeHistory().variance == 0.0


def test_shaping_errors():
    with pytest.raises(TadpolError, match="needs the horizontal velocities"):
        ShapingSpec(velocity_weight=1.0).apply(A)
    with pytest.raises(TadpolError, match="velocities have shape"):
        ShapingSpec(velocity_weight=1.0).apply(A, V[:3])
    with pytest.raises(TadpolError, match="non-negative"):
        ShapingSpec(c1=-1.0)
    with pytest.raises(TadpolError, match="variance_warmup must be a non-negative whole number"):
        ShapingSpec(variance_warmup=2.5)
    with pytest.raises(TadpolError, match="variance_warmup must be a non-negative whole number"):
        ShapingSpec(variance_warmup=-1)
    with pytest.raises(TadpolError, match="1-D"):
        ShapingSpec().apply(np.zeros((2, 2)))
