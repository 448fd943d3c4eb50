"""The Text2Reward prompt: instruction + Pythonic state description -> "write compute_dense_reward".

Written after Text2Reward's zero-shot template (a system message describing the role and the
environment's state as a Python class; a user message with the instruction and the required
function format), adapted to what the sandbox runs: one argument `state`, a float result, no
imports (`np` and `math` are provided), only the state's attributes.
"""

from __future__ import annotations

from tadpol.rewards.text2reward.descriptions import DESCRIPTIONS, env_kind
from tadpol.rewards.text2reward.sandbox import ENTRY_POINT

TEMPLATE_VERSION = "tadpol-text2reward-v1"

SYSTEM = """You are an expert in robotics, reinforcement learning and code generation.
We are going to train a reinforcement learning agent in a simulated environment, and you will write
its dense reward function. The reward function is called once per environment step with the state
after the step. This is the state it receives, as a Python class (attribute: type  # meaning):

{description}
Typically a dense locomotion or balancing reward combines a few of these terms (only include the
ones the task needs): progress or speed in the intended direction, keeping the body at a healthy
height and orientation, staying alive, and a small penalty on the action magnitude."""

USER = """I want the agent to fulfil the following task: {instruction}

1. Think step by step about what this task means for this agent and which state attributes matter.
2. Then write a function in exactly this format:

```python
def {entry}(state) -> float:
    ...
    return reward
```

Rules for the code: it must not import anything (`np` is numpy and `math` is math, both already
available); use only the attributes of `state` listed above, numpy/math functions, arithmetic, if,
for loops over range/zip/enumerate, and helper functions you define; no I/O, no printing, no
attribute or name starting with an underscore, no try/except, no classes. Return one finite float.
Put the whole function in a single ```python code block."""


def messages(env: str, instruction: str) -> list[dict]:
    """The chat messages (OpenAI format) asking for a reward function for `instruction` on `env`."""
    kind = env_kind(env)
    return [
        {"role": "system", "content": SYSTEM.format(description=DESCRIPTIONS[kind])},
        {"role": "user", "content": USER.format(instruction=instruction.strip(), entry=ENTRY_POINT)},
    ]
