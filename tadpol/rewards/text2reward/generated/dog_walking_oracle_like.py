# tadpol text2reward reward function
# env: dog
# prompt: a dog walking
# produced_by: stand-in
# Written here by hand in Text2Reward's format (one function over the state description in
# tadpol/rewards/text2reward/descriptions.py) as a STAND-IN until a language-model endpoint is
# configured (TADPOL_LLM_BASE_URL, TADPOL_LLM_API_KEY, TADPOL_LLM_MODEL; then
# `python -m tadpol.rewards.text2reward.client --env ENV --prompt PROMPT --out FILE`).
# No language model wrote this function: results with it are not the paper's Text2Reward.
# ORACLE-LIKE: this function restates the env's own reward, dm_control's walk task (its speed
# tolerance around 1 m/s, its standing torso and pelvis heights, its uprightness), which no
# language model given the state description and the prompt would know. It is a baseline that
# knows the ground truth, kept as the named variant `oracle-like`; the default stand-in for this
# prompt is dog_walking.py.

WALK_SPEED = 1.0  # m/s: dm_control's walk task speed (the ground truth's constant)


def tolerance(x, low, high, margin):
    # dm_control's rewards.tolerance (gaussian sigmoid): 1 inside [low, high], ~0.1 one margin outside.
    if low <= x <= high:
        return 1.0
    d = (low - x) if x < low else (x - high)
    return math.exp(-2.3 * (d / margin) ** 2)


def compute_dense_reward(state) -> float:
    # Walking: move forward at a walking pace, stay up (torso and pelvis at standing height),
    # keep head, torso and pelvis upright, carry the weight on the feet, move smoothly.
    speed = tolerance(state.forward_velocity, WALK_SPEED, 2.0 * WALK_SPEED, WALK_SPEED)
    standing = tolerance(state.torso_height, 0.37, 10.0, 0.37) * tolerance(state.pelvis_height, 0.43, 10.0, 0.43)
    upright = float(np.mean(np.clip((state.upright + 1.0) / 2.0, 0.0, 1.0)))
    support = min(float(np.sum(state.touch_sensors)) / 100.0, 1.0)
    control = 0.01 * float(np.mean(np.square(state.action)))
    return standing * upright * (0.5 + 0.5 * support) * (0.2 + 0.8 * speed) - control
