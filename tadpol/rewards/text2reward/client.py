"""Asking a language model for a reward function: an OpenAI-compatible chat-completions client.

Off by default. The endpoint comes from the environment:

    TADPOL_LLM_BASE_URL   e.g. https://api.openai.com/v1 (POST {base}/chat/completions)
    TADPOL_LLM_API_KEY    sent as 'Authorization: Bearer KEY' (may be empty for a local server)
    TADPOL_LLM_MODEL      e.g. gpt-4o

    code = generate_reward_code("hopper", "a one-legged stick figure jumping forward", out="hop.py")

or `python -m tadpol.rewards.text2reward.client --env hopper --prompt "..." --out hop.py`.

The reply's first ```python block (or the whole reply) is the code. Models write
`import numpy as np` / `import math` out of habit even when told not to; those exact lines (and
nothing else) are dropped, because the sandbox refuses every import and provides `np` and `math`
itself. The code is then checked by the sandbox before it is written, with a header saying which
model at which address wrote it, when, from which template and instruction.
"""

from __future__ import annotations

import json
import os
import re
import urllib.error
import urllib.request
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from tadpol.errors import TadpolError
from tadpol.rewards.text2reward.descriptions import STATE_FIELDS, env_kind
from tadpol.rewards.text2reward.prompt_template import TEMPLATE_VERSION, messages
from tadpol.rewards.text2reward.sandbox import compile_reward

ENV_BASE_URL, ENV_API_KEY, ENV_MODEL = "TADPOL_LLM_BASE_URL", "TADPOL_LLM_API_KEY", "TADPOL_LLM_MODEL"
HARMLESS_IMPORTS = re.compile(r"^\s*(import numpy as np|import numpy|import math|from typing import [\w, ]+)\s*$")


@dataclass(frozen=True)
class Endpoint:
    base_url: str
    api_key: str
    model: str

    @classmethod
    def from_env(cls) -> Endpoint:
        base = os.environ.get(ENV_BASE_URL, "").strip()
        model = os.environ.get(ENV_MODEL, "").strip()
        if not base:
            raise TadpolError(f"no language-model endpoint is configured: set {ENV_BASE_URL} (e.g. "
                              f"https://api.openai.com/v1), {ENV_API_KEY} and {ENV_MODEL}, or score with a "
                              "checked-in or given reward function (--reward-code FILE)")
        if not model:
            raise TadpolError(f"{ENV_BASE_URL} is set but {ENV_MODEL} is not; name the chat model (e.g. gpt-4o)")
        return cls(base.rstrip("/"), os.environ.get(ENV_API_KEY, ""), model)


def chat(endpoint: Endpoint, chat_messages: list[dict], timeout_s: float = 120.0, temperature: float = 0.0) -> str:
    """The assistant's reply text to `chat_messages` (POST {base}/chat/completions)."""
    body = json.dumps({"model": endpoint.model, "messages": chat_messages, "temperature": temperature}).encode()
    headers = {"Content-Type": "application/json"}
    if endpoint.api_key:
        headers["Authorization"] = f"Bearer {endpoint.api_key}"
    request = urllib.request.Request(f"{endpoint.base_url}/chat/completions", data=body, headers=headers,
                                     method="POST")
    try:
        with urllib.request.urlopen(request, timeout=timeout_s) as response:
            payload = json.loads(response.read().decode("utf-8"))
    except urllib.error.HTTPError as e:
        detail = e.read().decode("utf-8", "replace").strip().splitlines()
        raise TadpolError(f"language-model endpoint {endpoint.base_url} answered HTTP {e.code}"
                          + (f": {detail[0][:200]}" if detail else "")) from None
    except (urllib.error.URLError, TimeoutError, OSError) as e:
        reason = getattr(e, "reason", e)
        raise TadpolError(f"cannot reach language-model endpoint {endpoint.base_url}: {reason}") from None
    except ValueError:
        raise TadpolError(f"language-model endpoint {endpoint.base_url} did not answer JSON") from None
    try:
        return payload["choices"][0]["message"]["content"]
    except (KeyError, IndexError, TypeError):
        raise TadpolError(f"language-model endpoint {endpoint.base_url} answered without "
                          "choices[0].message.content") from None


def extract_code(reply: str) -> str:
    """The first ```python (or bare ```) block of a reply, else the reply; harmless imports dropped."""
    match = re.search(r"```(?:python|py)?[ \t]*\n(.*?)```", reply, re.S)
    code = match.group(1) if match else reply
    lines = [line for line in code.splitlines() if not HARMLESS_IMPORTS.match(line)]
    return "\n".join(lines).strip() + "\n"


def header(env: str, instruction: str, produced_by: str, note: str) -> str:
    """The provenance header every reward-code file starts with (read back by `read_header`)."""
    lines = ["# tadpol text2reward reward function",
             f"# env: {env_kind(env)}",
             f"# prompt: {instruction.strip()}",
             f"# produced_by: {produced_by}"]
    lines += [f"# {line}" if line else "#" for line in note.splitlines()]
    return "\n".join(lines) + "\n"


def generate_reward_code(env: str, instruction: str, out: str | os.PathLike | None = None,
                         endpoint: Endpoint | None = None, timeout_s: float = 120.0) -> str:
    """Ask the configured model for a reward function; checked by the sandbox, written to `out` if given."""
    kind = env_kind(env)
    endpoint = endpoint or Endpoint.from_env()
    reply = chat(endpoint, messages(kind, instruction), timeout_s=timeout_s)
    code = extract_code(reply)
    compile_reward(code, STATE_FIELDS[kind])  # refuse before anything is written
    when = datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    text = header(kind, instruction, "llm",
                  f"Written by the language model {endpoint.model} at {endpoint.base_url} on {when}\n"
                  f"from the prompt template {TEMPLATE_VERSION} (tadpol.rewards.text2reward.prompt_template);\n"
                  "only harmless numpy/math import lines were dropped.") + "\n" + code
    if out is not None:
        Path(out).write_text(text)
    return text


def main(argv=None) -> int:
    import argparse

    parser = argparse.ArgumentParser(description="ask the configured language model for a text2reward function")
    parser.add_argument("--env", required=True)
    parser.add_argument("--prompt", required=True)
    parser.add_argument("--out", required=True, type=Path)
    args = parser.parse_args(argv)
    try:
        generate_reward_code(args.env, args.prompt, args.out)
    except TadpolError as e:
        print(f"error: {e}")
        return 2
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
