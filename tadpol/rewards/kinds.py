"""The rewards a run may train on that are no text reward: no prompt, no reward spec, no frames.

    gt        the env's own reward; nothing is relabelled
    none      the shaping terms alone (a text score of 0 per step): appendix B.4's speed-only
              baseline, `--reward none --velocity-weight 1`
    constant  1 per step (plus any shaping terms): survival alone. On a task that ends when the
              agent falls (Hopper, Walker2d, InvertedDoublePendulum) any positive reward per step
              teaches it to stay alive, and staying alive earns ground-truth return; this kind
              measures how much of a text reward's ground-truth return survival alone explains.

`none` and `constant` are relabelled like a text reward (tadpol.agents.relabel), with FIXED_SCORES
in place of a reward model's scores, so the shaping terms and the statistics take one code path.
"""

from __future__ import annotations

GT = "gt"
SHAPING_ONLY = "none"
CONSTANT = "constant"
NON_TEXT_REWARDS = (GT, SHAPING_ONLY, CONSTANT)

# How tables and plans name what a run of each kind trains on.
DESCRIPTIONS = {GT: "ground truth", SHAPING_ONLY: "no text reward: the velocity bonus alone",
                CONSTANT: "no text reward: 1 per step (survival alone), no frames rendered"}

# What each relabelled non-text kind scores every step with, before the shaping terms.
FIXED_SCORES = {SHAPING_ONLY: 0.0, CONSTANT: 1.0}


def shaping_problem(reward: str, velocity_weight, c1,
                    names: tuple[str, str] = ("velocity_weight", "c1")) -> str | None:
    """What a non-text kind refuses of the shaping terms, in one line (None: nothing); `names`
    spell the velocity weight and the penalty's scale as the caller's input does (flags, keys).

    `none` needs a velocity bonus (it is all the learner sees). Neither `none` nor `constant`
    takes the variance penalty: the variance of a fixed score is 0, so the penalty would be the
    constant c1 at every step."""
    if reward not in FIXED_SCORES:
        return None
    weight_name, c1_name = names
    if reward == SHAPING_ONLY and not (isinstance(velocity_weight, (int, float))
                                       and not isinstance(velocity_weight, bool) and velocity_weight > 0):
        return (f"the 'none' reward trains on the velocity bonus alone: give {weight_name} > 0 "
                f"and no {c1_name} (the variance penalty needs a text reward)")
    if c1:
        return (f"the {reward!r} reward scores every step alike, so the variance penalty would be "
                f"the constant c1 at every step: drop {c1_name} (the penalty needs a text reward)")
    return None
