"""The variance-penalty constants benchmarks/variance_spread.py derives, against hand computations."""

import importlib.util
import math
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "variance_spread.py"
spec = importlib.util.spec_from_file_location("variance_spread", SCRIPT)
variance_spread = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = variance_spread  # its dataclasses look their module up
spec.loader.exec_module(variance_spread)


def rows(v, r, v_end=None, warmup=5):
    return {f"var@{warmup}": v, "var@end": v if v_end is None else v_end, "median reward": r}


def test_variance_separates_the_prompts():
    out = variance_spread.implied_constants(rows(1e-3, 0.6), rows(1e-5, 0.4, v_end=2e-5),
                                            variance_spread.SpreadTargets())
    c2 = math.log(10) / 1e-3                    # the aligned prompt pays 0.1 of c1 after the warm-up
    p_u = math.exp(-c2 * 2e-5)                  # ~0.955 >= 0.9 at the end: the variance rule holds
    assert out["rule"] == "variance" and out["c2"] == pytest.approx(c2)
    assert out["c1"] == pytest.approx((0.6 + 0.4) / (0.1 + p_u))
    assert out["aligned net per step"] == pytest.approx(-out["unaligned net per step"])
    assert out["aligned net per step"] > 0


def test_variance_does_not_separate_so_the_rewards_must():
    # The variance grows over an episode: c2 comes from the largest (the aligned one's 5e-4 at the end).
    out = variance_spread.implied_constants(rows(5e-5, 0.55, v_end=5e-4), rows(4e-5, 0.5, v_end=3e-4),
                                            variance_spread.SpreadTargets())
    c2 = math.log(1 / 0.9) / 5e-4               # both still pay at least 0.9 of c1 all episode long
    p_a, p_u = 0.9, math.exp(-c2 * 3e-4)
    assert out["rule"] == "mean" and out["c2"] == pytest.approx(c2)
    assert out["c1"] == pytest.approx((0.55 + 0.5) / (p_a + p_u))
    assert 0.55 - p_a * out["c1"] > 0 > 0.5 - p_u * out["c1"]
