"""Text-Aware Diffusion Policies: reinforcement learning from a text prompt.

Frames an agent renders are scored by a frozen text-conditioned model (a text-to-image diffusion
model's noise-prediction error, CLIP similarity, ...), and the score is the agent's reward.
"""

__version__ = "0.1.0"
