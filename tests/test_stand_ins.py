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

# Runs in a fresh process: huggingface_hub reads HF_HUB_CACHE once, at import. Loads the families
# given before "--", then deletes the repository folders given after it and loads every family
# again: one process (its imports are most of its cost) for both the found and the missing models.
LOAD = """
import json, shutil, sys
from tadpol.errors import MissingModelError
from tadpol.rewards import RewardSpec, load_backbone
from tadpol.rewards.profiles import describe_model, model_kind
from study.plan import weights_here

def load(families):
    out = {}
    for family in families:
        spec = RewardSpec(family, "a dog walking", profile="paper")
        try:
            backbone = load_backbone(spec)
            out[family] = {"model": spec.resolved_model, "kind": model_kind(spec),
                           "backbone": type(backbone).__name__, "describes": describe_model(spec),
                           "plan": weights_here(spec)}
        except MissingModelError as error:
            out[family] = {"error": str(error), "plan": weights_here(spec)}
    return out

families, deleted = sys.argv[1:sys.argv.index("--")], sys.argv[sys.argv.index("--") + 1:]
before = load(families)
for folder in deleted:
    shutil.rmtree(folder)
print(json.dumps({"before": before, "after": load(families) if deleted else {}}))
"""
FAMILIES = ["tadpol", "clip", "vid-tadpol", "liv"]

pytestmark = pytest.mark.slow  # starts Ray, trains or runs the CLI end to end: `make test`, not `make check`


@pytest.fixture(scope="module")
def hub_cache(stand_in_hub):
    return stand_in_hub


def _load(cache: Path, families=FAMILIES, deleted=()) -> tuple[dict, dict]:
    """What the paper profile finds of each family in `cache`, then again once the stand-ins of
    the `deleted` families are gone."""
    env = dict(os.environ, HF_HUB_CACHE=str(cache), HF_HUB_OFFLINE="1")
    folders = [str(repo_folder(cache, PAPER_MODELS[family])) for family in deleted]
    done = subprocess.run([sys.executable, "-c", LOAD, *families, "--", *folders],
                          capture_output=True, text=True, env=env, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    found = json.loads(done.stdout.strip().splitlines()[-1])
    return found["before"], found["after"]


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


def test_the_paper_profile_resolves_every_model_from_the_cache_and_a_deleted_one_is_missing(
        hub_cache, tmp_path):
    cache = tmp_path / "hub"
    shutil.copytree(hub_cache, cache, symlinks=True)
    found, after_deleting = _load(cache, deleted=["liv", "tadpol"])
    assert set(found) == set(FAMILIES)
    for family, entry in found.items():
        assert entry.get("model") == PAPER_MODELS[family], entry
        assert entry["kind"] == "stand-in", entry           # the marker, read through the cache
        assert entry["plan"] == "yes (hub cache)", entry
        assert "stand-in" in entry["describes"]
    assert found["tadpol"]["backbone"] == "StableDiffusionBackbone"
    assert found["clip"]["backbone"] == "ClipBackbone"

    # A deleted stand-in is the usual one-line missing-model error; the others are untouched.
    for family in ("liv", "tadpol"):
        error = after_deleting[family]["error"]
        assert "\n" not in error
        assert f"{PAPER_MODELS[family]!r} is not on this machine" in error, error
        assert after_deleting[family]["plan"].startswith("no:"), after_deleting[family]
    for family in ("clip", "vid-tadpol"):
        assert after_deleting[family]["kind"] == "stand-in", after_deleting[family]


def test_stand_in_writing_is_deterministic_and_marked(hub_cache, tmp_path, tadpol_here):
    # Written again, by the command (in-process): the same contents, the same revisions.
    done = tadpol_here("models", "stand-ins", "--hub-cache", tmp_path / "hub")
    assert done.returncode == 0 and "stand-ins written; run the paper profile against them with " \
        f"HF_HUB_CACHE={tmp_path / 'hub'}" in done.stdout, done.stderr
    again = write_stand_in_cache(tmp_path / "hub")  # found, not rewritten
    first = {m: Path(p).name for m, p in write_stand_in_cache(hub_cache).items()}
    assert {m: Path(p).name for m, p in again.items()} == first
    for model, snapshot in again.items():
        assert f"{model}: {snapshot}" in done.stdout
    marker = json.loads((again[PAPER_MODELS["tadpol"]] / "tadpol_tiny.json").read_text())
    assert marker["kind"] == "stand-in" and marker["stands_in_for"] == PAPER_MODELS["tadpol"]
