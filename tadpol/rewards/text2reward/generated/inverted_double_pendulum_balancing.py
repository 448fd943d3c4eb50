# tadpol text2reward reward function
# env: inverted-double-pendulum
# prompt: a stick balancing vertically
# produced_by: stand-in
# Written here by hand in Text2Reward's format (one function over the state description in
# tadpol/rewards/text2reward/descriptions.py) as a STAND-IN until a language-model endpoint is
# configured (TADPOL_LLM_BASE_URL, TADPOL_LLM_API_KEY, TADPOL_LLM_MODEL; then
# `python -m tadpol.rewards.text2reward.client --env ENV --prompt PROMPT --out FILE`).
# No language model wrote this function: results with it are not the paper's Text2Reward.


def compute_dense_reward(state) -> float:
    # Balanced vertically: the tip high above the cart (1.2 m when both poles stand straight),
    # both poles near vertical, little swinging, and the cart near the middle of its track.
    tip_high = state.tip_height / 1.2
    lean = abs(state.pole_angles[0]) + abs(state.pole_angles[0] + state.pole_angles[1])
    still = math.exp(-0.05 * float(np.sum(np.square(state.pole_angular_velocities))))
    centred = math.exp(-0.5 * state.cart_position ** 2)
    alive = 1.0 if state.tip_height > 1.0 else 0.0
    return 2.0 * tip_high + math.exp(-5.0 * lean) + 0.5 * still + 0.2 * centred + alive
