"""Stand-in weights at the paper's model ids: the paper profile finds them through the loaders'
normal hub-cache lookup (nothing special-cased), and a missing one is the usual one-line error."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tadpol.rewards.profiles import PAPER_MODELS
from tadpol.rewards.stand_ins import repo_folder, write_stand_in_cache

# Runs in a fresh process: huggingface_hub reads HF_HUB_CACHE once, at import.
LOAD = """
import json, sys
from tadpol.errors import MissingModelError
from tadpol.rewards import RewardSpec, load_backbone
from tadpol.rewards.profiles import describe_model, model_kind
from study.plan import weights_here

out = {}
for family in sys.argv[1:]:
    spec = RewardSpec(family, "a dog walking", profile="paper")
    try:
        backbone = load_backbone(spec)
        out[family] = {"model": spec.resolved_model, "kind": model_kind(spec),
                       "backbone": type(backbone).__name__, "describes": describe_model(spec),
                       "plan": weights_here(spec)}
    except MissingModelError as error:
        out[family] = {"error": str(error), "plan": weights_here(spec)}
print(json.dumps(out))
"""
FAMILIES = ["tadpol", "clip", "vid-tadpol", "liv"]

pytestmark = pytest.mark.slow  # starts Ray, trains or runs the CLI end to end: `make test`, not `make check`


@pytest.fixture(scope="module")
def hub_cache(tmp_path_factory):
    cache = tmp_path_factory.mktemp("hub")
    write_stand_in_cache(cache)
    return cache


def _load(cache: Path, families=FAMILIES) -> dict:
    env = dict(os.environ, HF_HUB_CACHE=str(cache), HF_HUB_OFFLINE="1")
    done = subprocess.run([sys.executable, "-c", LOAD, *families], capture_output=True, text=True,
                          env=env, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_the_cache_is_laid_out_as_a_hub_download(hub_cache):
    for model in PAPER_MODELS.values():
        repo = repo_folder(hub_cache, model)
        # models--ORG--NAME, as huggingface_hub names a repository's folder
        org, name = model.removeprefix("hf-hub:").split("/")
        assert repo.name == f"models--{org}--{name}"
        revision = (repo / "refs" / "main").read_text()
        files = [p for p in (repo / "snapshots" / revision).rglob("*") if not p.is_dir()]
        assert files
        for link in files:
            assert link.is_symlink() and not os.path.isabs(os.readlink(link))
            blob = link.resolve()
            assert blob.parent == (repo / "blobs").resolve()
            assert blob.name == hashlib.sha256(blob.read_bytes()).hexdigest()


def test_the_paper_profile_resolves_every_model_from_the_cache(hub_cache):
    found = _load(hub_cache)
    assert set(found) == set(FAMILIES)
    for family, entry in found.items():
        assert entry.get("model") == PAPER_MODELS[family], entry
        assert entry["kind"] == "stand-in", entry           # the marker, read through the cache
        assert entry["plan"] == "yes (hub cache)", entry
        assert "stand-in" in entry["describes"]
    assert found["tadpol"]["backbone"] == "StableDiffusionBackbone"
    assert found["clip"]["backbone"] == "ClipBackbone"


def test_a_deleted_stand_in_is_the_usual_missing_model_line(hub_cache, tmp_path):
    cache = tmp_path / "hub"
    shutil.copytree(hub_cache, cache, symlinks=True)
    shutil.rmtree(repo_folder(cache, PAPER_MODELS["liv"]))
    shutil.rmtree(repo_folder(cache, PAPER_MODELS["tadpol"]))
    found = _load(cache, ["liv", "tadpol", "clip"])
    for family in ("liv", "tadpol"):
        error = found[family]["error"]
        assert "\n" not in error
        assert f"{PAPER_MODELS[family]!r} is not on this machine" in error, error
        assert found[family]["plan"].startswith("no:"), found[family]
    assert found["clip"]["kind"] == "stand-in"  # the others are untouched


def test_stand_in_writing_is_deterministic_and_marked(hub_cache, tmp_path):
    again = write_stand_in_cache(tmp_path / "hub")
    first = {m: Path(p).name for m, p in write_stand_in_cache(hub_cache).items()}
    assert {m: Path(p).name for m, p in again.items()} == first  # same contents, same revision
    marker = json.loads((again[PAPER_MODELS["tadpol"]] / "tadpol_tiny.json").read_text())
    assert marker["kind"] == "stand-in" and marker["stands_in_for"] == PAPER_MODELS["tadpol"]
