# tadpol text2reward reward function
# env: dog
# prompt: a dog walking
# produced_by: stand-in
# Written here by hand in Text2Reward's format (one function over the state description in
# tadpol/rewards/text2reward/descriptions.py) as a STAND-IN until a language-model endpoint is
# configured (TADPOL_LLM_BASE_URL, TADPOL_LLM_API_KEY, TADPOL_LLM_MODEL; then
# `python -m tadpol.rewards.text2reward.client --env ENV --prompt PROMPT --out FILE`).
# No language model wrote this function: results with it are not the paper's Text2Reward.
# It uses only what Text2Reward's template gives a language model: the state description's fields
# and the prompt's words. Nothing of the env's own reward (dm_control's walk task: its target
# speed, standing heights, tolerance shapes) is in it; dog_walking_oracle_like.py restates that.


def compute_dense_reward(state) -> float:
    # "walking": move forward, along the torso's forward axis. tanh saturates, so running flat out
    # earns little more than a steady walk.
    progress = math.tanh(state.forward_velocity)
    # A walking dog is on its feet: skull, torso and pelvis z axes pointing up (1 = upright) and
    # the soles and palms touching the ground.
    upright = float(np.mean(state.upright))
    feet_down = float(np.mean(state.touch_sensors > 0.0))
    # Straight ahead, not sideways; and do not waste effort.
    sideways = abs(float(state.com_velocity[1]))
    effort = float(np.mean(np.square(state.action)))
    return progress + 0.5 * upright + 0.25 * feet_down - 0.1 * sideways - 0.01 * effort
