# tadpol text2reward reward function
# env: walker2d
# prompt: a stick figure walking across a grid floor
# produced_by: stand-in
# Written here by hand in Text2Reward's format (one function over the state description in
# tadpol/rewards/text2reward/descriptions.py) as a STAND-IN until a language-model endpoint is
# configured (TADPOL_LLM_BASE_URL, TADPOL_LLM_API_KEY, TADPOL_LLM_MODEL; then
# `python -m tadpol.rewards.text2reward.client --env ENV --prompt PROMPT --out FILE`).
# No language model wrote this function: results with it are not the paper's Text2Reward.


def compute_dense_reward(state) -> float:
    # "Walking across" the floor: speed along x in either direction, capped at a walking pace;
    # an upright torso at standing height; the feet taking turns (one low, one lifted).
    speed = min(abs(state.x_velocity), 2.0)
    height = math.exp(-4.0 * (state.torso_height - 1.25) ** 2)
    upright = math.exp(-2.0 * state.torso_angle ** 2)
    alternating = min(abs(state.foot_heights[0] - state.foot_heights[1]), 0.2)
    healthy = 1.0 if (0.8 < state.torso_height < 2.0 and abs(state.torso_angle) < 1.0) else 0.0
    control = 1e-3 * float(np.sum(np.square(state.action)))
    return speed + 0.5 * height * upright + alternating + healthy - control
