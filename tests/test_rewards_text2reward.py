"""Text2Reward: generated functions over the env state, the sandbox that runs them, the
OpenAI-compatible client (against a fake server on 127.0.0.1), and `tadpol score`."""

from __future__ import annotations

import json
import math
import threading
import time
from http.server import BaseHTTPRequestHandler, HTTPServer

import numpy as np
import pandas as pd
import pytest

from tadpol.errors import TadpolError
from tadpol.rewards import RewardSpec, build, is_stand_in, stand_in_note
from tadpol.rewards.text2reward import GENERATED, STATE_FIELDS, generated_index, read_state
from tadpol.rewards.text2reward.client import Endpoint, extract_code, generate_reward_code
from tadpol.rewards.text2reward.descriptions import check_state
from tadpol.rewards.text2reward.prompt_template import messages
from tadpol.rewards.text2reward.sandbox import SandboxError, State, compile_reward

WALK = "a stick figure walking across a grid floor"


def walker_state(**changes):
    state = {"x_position": 3.0, "x_velocity": -1.5, "torso_height": 1.05, "torso_angle": 0.3, "z_velocity": 0.1,
             "angular_velocity": -0.2, "joint_angles": np.zeros(6), "joint_velocities": np.zeros(6),
             "foot_heights": np.array([0.1, 0.4]), "action": np.array([1.0, -1.0, 0.5, 0.0, 0.0, 0.0]), "dt": 0.008}
    state.update(changes)
    return state


def test_checked_in_function_computes_the_expected_value():
    model = build(RewardSpec("text2reward", WALK, options={"env": "walker2d"}))
    assert model.needs == "state" and model.spec.input_kind == "state"
    assert model.code_file.name == "walker2d_walking.py"
    # The function's terms, by hand, on this known state.
    speed = min(1.5, 2.0)
    height = math.exp(-4.0 * (1.05 - 1.25) ** 2)
    upright = math.exp(-2.0 * 0.3 ** 2)
    alternating = min(0.3, 0.2)
    control = 1e-3 * (1 + 1 + 0.25)
    expected = speed + 0.5 * height * upright + alternating + 1.0 - control
    r = model.score_states([walker_state(), walker_state(torso_height=0.5)], [0, 0], [0, 1])
    assert r.dtype == np.float32
    np.testing.assert_allclose(r[0], expected, rtol=1e-6)
    assert r[1] < r[0] - 0.9  # unhealthy: no healthy bonus
    assert is_stand_in(model.spec) and "hand-written stand-in" in stand_in_note(model.spec)


def test_every_checked_in_function_has_a_header_and_loads():
    assert {(e["env"], e["prompt"]) for e in generated_index()} == {
        ("dog", "a dog walking"), ("walker2d", WALK), ("inverted-double-pendulum", "a stick balancing vertically"),
        ("hopper", "a one-legged stick figure jumping forward over a grid floor")}
    for entry in generated_index():
        text = (GENERATED / entry["file"]).read_text()
        assert text.startswith("# tadpol text2reward reward function\n")
        assert "# produced_by: stand-in" in text and "No language model wrote this function" in text
        compile_reward(text, STATE_FIELDS[entry["env"]])


@pytest.mark.parametrize("code,rule", [
    ("import os\ndef compute_dense_reward(state):\n    return 0.0", "no imports"),
    ("def compute_dense_reward(state):\n    import os\n    return 0.0", "no imports"),
    ("def compute_dense_reward(state):\n    return __import__('os').getpid()", "no underscore names"),
    ("def compute_dense_reward(state):\n    open('x')\n    return 0.0", "no I/O"),
    ("def compute_dense_reward(state):\n    return ().__class__.__bases__", "no underscore names"),
    ("def compute_dense_reward(state):\n    return eval('1')", "no code execution"),
    ("def compute_dense_reward(state):\n    return getattr(state, 'x')", "no reflection"),
    ("def compute_dense_reward(state):\n    return state.qpos.tofile('x')", "attribute not allowed"),
    ("def compute_dense_reward(state):\n    state.x_velocity = 1\n    return 0.0", "read-only attributes"),
    ("def compute_dense_reward(state):\n    try:\n        return 1.0\n    except Exception:\n        return 0.0",
     "statement not allowed"),
    ("class A:\n    pass\ndef compute_dense_reward(state):\n    return 0.0", "top level"),
    ("def reward(state):\n    return 0.0", "entry point"),
    ("def compute_dense_reward(state):\n    return np.zeros(10**9).sum()", "attribute not allowed"),
])
def test_sandbox_refuses_with_the_rule(code, rule):
    with pytest.raises(SandboxError, match=f"rule: {rule}") as err:
        compile_reward(code, STATE_FIELDS["walker2d"])
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("body,rule", [
    ("    while True:\n        pass\n    return 0.0", "time limit"),
    ("    x = 0\n    while True:\n        x = x + 1\n", "time limit"),
    ("    return sum(range(10**12))", "size limit"),
    ("    return float(len([0] * 10**9))", "size limit"),
    ("    return float(10 ** 10 ** 10)", "size limit"),
    ("    rows = [[0.0] * 1000] * 1000\n    return float(np.sum(rows))", "size limit"),
])
def test_sandbox_stops_runaway_code_within_the_time_limit(body, rule):
    fn = compile_reward("def compute_dense_reward(state):\n" + body, STATE_FIELDS["walker2d"], time_limit_s=0.2)
    start = time.perf_counter()
    with pytest.raises(SandboxError, match=f"rule: {rule}"):
        fn(State(walker_state()))
    assert time.perf_counter() - start < 5.0  # 0.2 s budget; generous for a loaded machine


def test_sandbox_runs_ordinary_code_and_reports_its_errors():
    code = ("SCALE = 2.0\n\ndef helper(v):\n    return float(np.linalg.norm(v))\n\n"
            "def compute_dense_reward(state) -> float:\n"
            "    total = 0.0\n    for i, a in enumerate(state.action):\n        total += a ** 2\n"
            "    parts = {'speed': abs(state.x_velocity), 'feet': helper(state.foot_heights)}\n"
            "    return SCALE * parts['speed'] - total + math.sqrt(parts['feet']), parts\n")
    fn = compile_reward(code, STATE_FIELDS["walker2d"])
    s = walker_state()
    assert fn(State(s)) == pytest.approx(2 * 1.5 - 2.25 + math.sqrt(math.hypot(0.1, 0.4)))
    bad = compile_reward("def compute_dense_reward(state):\n    return state.joint_angles[10]",
                         STATE_FIELDS["walker2d"])
    with pytest.raises(SandboxError, match="failed at line 2: IndexError"):
        bad(State(s))
    nan = compile_reward("def compute_dense_reward(state):\n    return float('nan')", STATE_FIELDS["walker2d"])
    with pytest.raises(SandboxError, match="not a finite number"):
        nan(State(s))
    mutate = compile_reward("def compute_dense_reward(state):\n    state.action[0] = 1.0\n    return 0.0",
                            STATE_FIELDS["walker2d"])
    with pytest.raises(SandboxError, match="read-only"):  # the state's arrays cannot be changed
        mutate(State(check_state(s, "walker2d")))


class _FakeLLM(BaseHTTPRequestHandler):
    requests: list = []
    reply = ""

    def do_POST(self):  # the name http.server calls
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        type(self).requests.append({"path": self.path, "auth": self.headers.get("Authorization"), "body": body})
        data = json.dumps({"choices": [{"message": {"role": "assistant", "content": type(self).reply}}]}).encode()
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def log_message(self, *args):
        pass


@pytest.fixture()
def fake_llm(monkeypatch):
    server = HTTPServer(("127.0.0.1", 0), _FakeLLM)
    server.timeout = 5
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    monkeypatch.setenv("TADPOL_LLM_BASE_URL", f"http://127.0.0.1:{server.server_address[1]}/v1")
    monkeypatch.setenv("TADPOL_LLM_API_KEY", "sk-test")
    monkeypatch.setenv("TADPOL_LLM_MODEL", "fake-model")
    _FakeLLM.requests = []
    try:
        yield _FakeLLM
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=5)


def test_client_turns_a_fake_endpoints_reply_into_a_working_reward(fake_llm, tmp_path):
    fake_llm.reply = ("Step 1: the walker should move forward while upright.\n```python\nimport numpy as np\n\n"
                      "def compute_dense_reward(state) -> float:\n"
                      "    return state.x_velocity + 0.5 * np.cos(state.torso_angle)\n```\nDone.")
    out = tmp_path / "walk.py"
    text = generate_reward_code("walker2d", WALK, out=out, timeout_s=10)
    (request,) = fake_llm.requests
    assert request["path"] == "/v1/chat/completions" and request["auth"] == "Bearer sk-test"
    assert request["body"]["model"] == "fake-model"
    assert "torso_height: float" in request["body"]["messages"][0]["content"]
    assert WALK in request["body"]["messages"][1]["content"]
    assert "import numpy" not in text and "# produced_by: llm" in text and "fake-model" in text
    spec = RewardSpec("text2reward", WALK, options={"code_file": str(out)})  # env from the header
    model = build(spec)
    assert model.env == "walker2d"
    r = model.score_states([walker_state()], [0], [0])
    np.testing.assert_allclose(r, [-1.5 + 0.5 * math.cos(0.3)], rtol=1e-6)
    assert not is_stand_in(spec) and stand_in_note(spec) is None


def test_client_refuses_bad_code_and_is_off_by_default(fake_llm, monkeypatch, tmp_path):
    fake_llm.reply = "```python\nimport os\ndef compute_dense_reward(state):\n    return 0.0\n```"
    with pytest.raises(SandboxError, match="rule: no imports"):
        generate_reward_code("hopper", "hop", out=tmp_path / "x.py", timeout_s=10)
    assert not (tmp_path / "x.py").exists()
    monkeypatch.delenv("TADPOL_LLM_BASE_URL")
    with pytest.raises(TadpolError, match="no language-model endpoint is configured: set TADPOL_LLM_BASE_URL"):
        Endpoint.from_env()


def test_prompt_template_and_code_extraction():
    msgs = messages("dog-walk", "a dog walking")
    assert msgs[0]["role"] == "system" and "class DogState" in msgs[0]["content"]
    assert "a dog walking" in msgs[1]["content"] and "def compute_dense_reward(state) -> float" in msgs[1]["content"]
    assert extract_code("no fences\ndef f(): pass") == "no fences\ndef f(): pass\n"


def test_frames_are_refused_and_states_are_checked():
    model = build(RewardSpec("text2reward", WALK, options={"env": "walker2d"}))
    with pytest.raises(TadpolError, match="scores the env state, not frames"):
        model.score(np.zeros((1, 8, 8, 3), np.uint8), [0], [0])
    with pytest.raises(TadpolError, match="lacks foot_heights"):
        model.score_states([{k: v for k, v in walker_state().items() if k != "foot_heights"}], [0], [0])
    with pytest.raises(TadpolError, match="no checked-in text2reward function for hopper"):
        build(RewardSpec("text2reward", "a hopper dancing", options={"env": "hopper"}))
    with pytest.raises(TadpolError, match="needs the env"):
        build(RewardSpec("text2reward", WALK))


def test_read_state_gives_every_described_field():
    from tadpol.envs import make

    for name, kind in (("hopper", "hopper"), ("walker2d", "walker2d"),
                       ("inverted-double-pendulum", "inverted-double-pendulum"), ("dog-walk", "dog")):
        env = make(name)
        try:
            env.reset(seed=0)
            action = env.action_space.sample()
            _, _, _, _, info = env.step(action)
            state = read_state(env, info, action)
        finally:
            env.close()
        assert list(state) == list(STATE_FIELDS[kind]) or set(state) == set(STATE_FIELDS[kind]), name
        assert state["x_velocity" if kind in ("hopper", "walker2d") else "dt"] == pytest.approx(
            info["x_velocity"] if kind in ("hopper", "walker2d") else env.unwrapped.dt)
        np.testing.assert_allclose(state["action"], action)


@pytest.mark.slow
def test_tadpol_score_runs_text2reward_and_refuses_videos_and_bad_code(tmp_path, monkeypatch, refused):
    from tadpol.cli import main  # in-process: what the shell command runs

    monkeypatch.setenv("TADPOL_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "t.csv"
    score = ["score", "--reward", "text2reward"]
    assert main([*score, "--prompt", "a stick balancing vertically", "--env", "inverted-double-pendulum",
                 "--steps", "8", "--size", "32", "--out", str(out)]) == 0
    table = pd.read_csv(out)
    assert len(table) == 8 and np.isfinite(table["reward"]).all() and table["reward"].std() > 0
    assert table["note"].str.startswith("text2reward: hand-written stand-in").all()

    bad = tmp_path / "bad.py"
    bad.write_text("# env: hopper\ndef compute_dense_reward(state):\n    return ().__class__\n")
    video = tmp_path / "v.mp4"
    video.write_bytes(b"")
    refused([*score, "--prompt", "x", str(video), "--reward-code", str(bad), "--out", str(out)],
            "scores the env's state")
    refused([*score, "--prompt", "x", "--env", "hopper", "--steps", "3", "--size", "32", "--reward-code", str(bad),
             "--out", str(out)], "rule: no underscore names")


# --- the dog's two stand-ins: from the template's inputs (default), and oracle-like ---------------

def dog_state(**changes):
    state = {"torso_height": 0.5, "pelvis_height": 0.6, "upright": np.array([1.0, 0.8, 0.6]),
             "forward_velocity": 0.5, "com_velocity": np.array([0.5, -0.2, 0.0]), "distance": 2.0,
             "joint_angles": np.zeros(73), "joint_velocities": np.zeros(73), "foot_forces": np.zeros(12),
             "touch_sensors": np.array([10.0, 0.0, 5.0, 0.0]), "action": np.full(38, 0.5), "dt": 0.03}
    state.update(changes)
    return state


def dog_walking(variant=None):
    options = {"env": "dog-run", **({"variant": variant} if variant else {})}
    return build(RewardSpec("text2reward", "a dog walking", options=options))


def test_dog_default_stand_in_uses_only_the_template_inputs():
    model = dog_walking()
    assert model.code_file.name == "dog_walking.py"
    source = "\n".join(line.split("#")[0] for line in model.code.lower().splitlines())  # code, not comments
    # Nothing of dm_control's walk reward: its tolerance helper, its walk speed, its standing heights.
    for term in ("tolerance", "walk_speed", "0.37", "0.43"):
        assert term not in source, term
    # Its terms by hand: tanh(forward speed) + 0.5 mean(upright) + 0.25 (feet touching) - 0.1 |sideways|
    # - 0.01 mean(action^2).
    expected = math.tanh(0.5) + 0.5 * 0.8 + 0.25 * 0.5 - 0.1 * 0.2 - 0.01 * 0.25
    lying = dog_state(upright=np.array([0.0, 0.0, 0.0]), touch_sensors=np.zeros(4), forward_velocity=0.0)
    r = model.score_states([dog_state(), lying], [0, 0], [0, 1])
    np.testing.assert_allclose(r[0], expected, rtol=1e-6)
    np.testing.assert_allclose(r[1], -0.1 * 0.2 - 0.01 * 0.25, rtol=1e-6)
    note = stand_in_note(model.spec)
    assert "hand-written stand-in" in note and "oracle-like" not in note
    # What the template hands a language model carries no task targets either.
    assert "walk task" not in messages("dog-walk", "a dog walking")[1]["content"]


def test_dog_oracle_like_stand_in_restates_the_walk_reward_and_says_so():
    model = dog_walking("oracle-like")
    assert model.code_file.name == "dog_walking_oracle_like.py"
    assert "def tolerance" in model.code and "WALK_SPEED = 1.0" in model.code and "ORACLE-LIKE" in model.code
    # By hand: standing (0.5 >= 0.37, 0.6 >= 0.43: 1) x upright mean((u + 1) / 2) = 0.9 x support
    # (0.5 + 0.5 min(15 / 100, 1)) x speed (0.2 + 0.8 exp(-2.3 (0.5 / 1)^2), 0.5 m/s below the
    # walk speed 1) - control 0.01 mean(action^2).
    speed = math.exp(-2.3 * 0.5 ** 2)
    expected = 1.0 * 0.9 * (0.5 + 0.5 * 0.15) * (0.2 + 0.8 * speed) - 0.01 * 0.25
    at_pace = dog_state(forward_velocity=1.5)  # inside [1, 2] m/s: speed term 1
    r = model.score_states([dog_state(), at_pace], [0, 0], [0, 1])
    np.testing.assert_allclose(r[0], expected, rtol=1e-6)
    np.testing.assert_allclose(r[1], 0.9 * 0.575 * 1.0 - 0.0025, rtol=1e-6)
    assert "oracle-like: restates the env's reward" in stand_in_note(model.spec)
    from tadpol.rewards.profiles import describe_model
    assert describe_model(model.spec) == "text2reward (stand-in, oracle-like)"
    assert describe_model(dog_walking().spec) == "text2reward (stand-in)"


def test_text2reward_variant_errors():
    with pytest.raises(TadpolError, match="text2reward variant"):
        dog_walking("best")
    with pytest.raises(TadpolError, match=r"no checked-in text2reward function .*variant oracle-like"):
        build(RewardSpec("text2reward", WALK, options={"env": "walker2d", "variant": "oracle-like"}))
    with pytest.raises(TadpolError, match="not both"):
        RewardSpec("text2reward", WALK, options={"env": "walker2d", "variant": "oracle-like", "code_file": "x.py"})


def test_text2reward_trial_is_keyed_by_its_code(tmp_path):
    from study.sweep import Trial

    code = tmp_path / "reward.py"
    code.write_text("# env: dog\ndef compute_dense_reward(state):\n    return 1.0\n")
    trial = Trial("s", "dog-run", "Text2Reward", "text2reward", "a dog walking", 0, 100, "tdmpc",
                  {"options": {"code_file": str(code)}}, {})
    before = trial.trial_id
    code.write_text("# env: dog\ndef compute_dense_reward(state):\n    return 2.0\n")
    assert trial.trial_id != before
    oracle = Trial("s", "dog-run", "Text2Reward", "text2reward", "a dog walking", 0, 100, "tdmpc",
                   {"options": {"variant": "oracle-like"}}, {})
    default = Trial("s", "dog-run", "Text2Reward", "text2reward", "a dog walking", 0, 100, "tdmpc", {}, {})
    assert oracle.trial_id != default.trial_id
