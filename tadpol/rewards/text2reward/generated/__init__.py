"""Checked-in Text2Reward reward functions (index.json lists them by env and prompt).

These files are DATA, not modules: never import them. They are read as text and run through
tadpol.rewards.text2reward.sandbox. Each starts with a header saying how it was produced.
"""
