# tadpol text2reward reward function
# env: hopper
# prompt: a one-legged stick figure jumping forward over a grid floor
# produced_by: stand-in
# Written here by hand in Text2Reward's format (one function over the state description in
# tadpol/rewards/text2reward/descriptions.py) as a STAND-IN until a language-model endpoint is
# configured (TADPOL_LLM_BASE_URL, TADPOL_LLM_API_KEY, TADPOL_LLM_MODEL; then
# `python -m tadpol.rewards.text2reward.client --env ENV --prompt PROMPT --out FILE`).
# No language model wrote this function: results with it are not the paper's Text2Reward.


def compute_dense_reward(state) -> float:
    # Forward progress is the task; hopping means leaving the floor, so a small bonus for foot
    # clearance; stay healthy (upright torso at a hopping height); do not waste torque.
    forward = state.x_velocity
    clearance = min(max(state.foot_height - 0.1, 0.0), 0.3)
    healthy = 1.0 if (state.torso_height > 0.7 and abs(state.torso_angle) < 0.2) else 0.0
    upright = math.exp(-10.0 * state.torso_angle ** 2)
    control = 1e-3 * float(np.sum(np.square(state.action)))
    return forward + 0.5 * clearance + healthy * (0.5 + 0.5 * upright) - control
