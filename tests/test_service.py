"""The shared reward service: one actor per model, exact numbers, coalescing, fault tolerance."""

from __future__ import annotations

import time

import numpy as np
import pytest
import ray

from tadpol.rewards import RewardSpec, build, load_backbone
from tadpol.service import RewardClient, get_or_create, service_name, shutdown_services

pytestmark = pytest.mark.slow  # starts Ray, trains or runs the CLI end to end: `make test`, not `make check`


def _frames(n, seed=0, size=(24, 20)):
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (n, *size, 3), dtype=np.uint8)


def _keys(n, episodes=3):
    return np.arange(n) % episodes, np.arange(n) // episodes


def _tiny_spec(tmp_model_dir, **kw):
    return RewardSpec(family="tadpol", model=str(tmp_model_dir), **kw)


@pytest.fixture(scope="module")
def tiny_sd(tiny_model):
    return tiny_model("tiny-sd")


# Rows of the request that keeps the actor busy while other requests arrive: four forward chunks of
# the tiny model, over half a second on an idle core (the requests that must queue behind it
# leave 0.2 s after it).
BUSY_ROWS = 128


def test_two_callers_share_one_actor_and_one_forward_pass(local_ray, tiny_sd):
    spec_a = _tiny_spec(tiny_sd, prompt="a stick figure walking", noise_level=450)
    spec_b = _tiny_spec(tiny_sd, prompt="a dog rolling on the ground", noise_level=300,
                        schedule="per-frame")
    assert service_name(spec_a) == service_name(spec_b)
    frames_a, frames_b = _frames(7, seed=1), _frames(5, seed=2, size=(97, 131))
    client_a, client_b = RewardClient(spec_a), RewardClient(spec_b)
    busy_frames = _frames(BUSY_ROWS, seed=9)
    # Both handles resolved and the model loaded beforehand: the busy request starts at once, and
    # a and b leave back to back.
    assert ray.get(client_a.handles[0].ping.remote()) == ray.get(client_b.handles[0].ping.remote())
    before = client_a.service_stats()[0]
    # A long request occupies the actor's worker; a and b arrive while it computes and wait in
    # its queue, so the next forward pass takes both.
    busy = client_a.handles[0].score.remote(spec_a.to_dict(), busy_frames, *_keys(BUSY_ROWS))
    time.sleep(0.2)
    ref_a = client_a.handles[0].score.remote(spec_a.to_dict(), frames_a, *_keys(7))
    ref_b = client_b.handles[0].score.remote(spec_b.to_dict(), frames_b, *_keys(5))
    _, served_a, served_b = ray.get([busy, ref_a, ref_b])
    after = client_b.service_stats()[0]

    assert after["pid"] == before["pid"], "two actors were started for one model"
    assert after["requests"] - before["requests"] == 3
    new_passes = after["forward_calls"] - before["forward_calls"]
    new_batches = after["recent_batch_rows"][-new_passes:]
    # a and b in one pass: after the busy request's ([128, 12]), or, had the busy request not
    # started yet, all three together ([140]); never a or b alone.
    assert new_batches in ([BUSY_ROWS, 7 + 5], [BUSY_ROWS + 7 + 5]), new_batches

    # Batched with each other (and padded to one fixed shape), each caller gets exactly the
    # numbers the in-process model gives it alone.
    local = load_backbone(spec_a)
    alone_a = build(spec_a, local).score(frames_a, *_keys(7))
    alone_b = build(spec_b, local).score(frames_b, *_keys(5))
    np.testing.assert_array_equal(served_a, alone_a)
    np.testing.assert_array_equal(served_b, alone_b)
    assert not np.allclose(served_a[:5], served_b)
    assert after["prompts_cached"] == 2
    from ray.util import list_named_actors

    sd_services = [a for a in list_named_actors(all_namespaces=True)
                   if a["name"].startswith("tadpol-reward-sd-")]
    assert len(sd_services) == 1, sd_services


def test_client_through_service_equals_in_process(local_ray):
    spec = RewardSpec(family="stub", prompt="a one-legged stick figure jumping forward")
    frames = _frames(300, seed=3)
    served = RewardClient(spec, request_rows=64).score(frames, *_keys(300))
    local = RewardClient(spec, use_service=False).score(frames, *_keys(300))
    np.testing.assert_array_equal(served, local)


def test_the_authors_preset_through_the_service_equals_in_process(local_ray, tiny_sd):
    # The spec travels as a dict: the drawn-per-episode noise level must survive the trip.
    from tadpol.rewards.presets import with_preset

    spec = _tiny_spec(tiny_sd, prompt="a stick figure walking", seed=2, **with_preset("authors", "tadpol", {}))
    frames = _frames(12, seed=5)
    served = RewardClient(spec).score(frames, *_keys(12, episodes=4))
    local = RewardClient(spec, use_service=False).score(frames, *_keys(12, episodes=4))
    np.testing.assert_allclose(served, local, rtol=1e-4, atol=1e-5)
    fixed = RewardClient(spec.replace(noise_level_range=None), use_service=False).score(frames, *_keys(12, episodes=4))
    assert not np.allclose(served, fixed, rtol=1e-4, atol=1e-5)


def _pair_spec() -> RewardSpec:
    """A committed pocket pair model (it reads each frame's predecessor), served by two replicas
    in the tests below."""
    from tadpol.rewards.pocket import resolve_model

    return RewardSpec(family="tadpol", prompt="walking forward", model=resolve_model("pocket", "walker2d"),
                      noise_level=450, contrastive=True, options={"contrastive_form": "sigmoid"})


def test_replicas_share_a_call_by_whole_episodes_and_score_as_one_model(local_ray):
    # A pair model reads each frame's predecessor from its own request, so a call cut inside an
    # episode would score differently: cut by whole episodes over two replicas, it gives the
    # in-process numbers bit for bit.
    from tadpol.service import ServiceOptions

    spec = _pair_spec()
    made = get_or_create(spec, ServiceOptions(replicas=2))  # what a sweep's driver does
    client = RewardClient(spec)  # what a trial does: it asks for one and finds both by name
    assert len(client.handles) == 2
    assert len({ray.get(h.ping.remote()) for h in made}) == 2, "the replicas are one actor"
    lengths = [25, 30, 10, 40, 33, 17]
    episodes = np.repeat(np.arange(len(lengths)), lengths)
    steps = np.concatenate([np.arange(n) for n in lengths])
    frames = _frames(len(episodes), size=(32, 32))
    by_hand = build(spec).score(frames, episodes, steps)
    before = [s["frames"] for s in client.service_stats()]
    np.testing.assert_array_equal(client.score(frames, episodes, steps), by_hand)
    shares = [s["frames"] - b for s, b in zip(client.service_stats(), before)]
    # Whole episodes each, longest first to the lighter: {40, 25, 10} and {33, 30, 17}.
    assert sorted(shares) == [75, 80]
    # Requests of at most ~40 rows: four, still whole episodes, still the same numbers.
    small = RewardClient(spec, request_rows=40)
    np.testing.assert_array_equal(small.score(frames, episodes, steps), by_hand)


def test_concurrent_requests_are_coalesced(local_ray):
    spec = RewardSpec(family="stub", prompt="a stick balancing vertically")
    (handle,) = get_or_create(spec)
    frames = _frames(8, seed=4)
    before = ray.get(handle.stats.remote())
    refs = [handle.score.remote(spec.to_dict(), frames, *_keys(8)) for _ in range(40)]
    results = ray.get(refs)
    after = ray.get(handle.stats.remote())
    expected = build(spec).score(frames, *_keys(8))
    for r in results:
        np.testing.assert_array_equal(r, expected)
    forward_calls = after["forward_calls"] - before["forward_calls"]
    assert after["frames"] - before["frames"] == 320
    assert forward_calls < 40, "every request ran its own forward pass"


def test_killing_the_actor_mid_stream_loses_nothing(local_ray, tiny_sd):
    spec = _tiny_spec(tiny_sd, prompt="a dog walking", schedule="per-episode")
    (handle,) = get_or_create(spec)
    pid_before = ray.get(handle.stats.remote())["pid"]
    batches = [_frames(5, seed=10 + i) for i in range(6)]
    keys = [(np.full(5, i), np.arange(5)) for i in range(6)]
    refs = [handle.score.remote(spec.to_dict(), f, *k) for f, k in zip(batches, keys)]
    _, unanswered = ray.wait(refs, num_returns=len(refs), timeout=0)
    ray.kill(handle, no_restart=False)  # the service crashes with requests in flight
    served = ray.get(refs, timeout=300)
    restarted = ray.get(handle.stats.remote())
    assert unanswered, "every request was answered before the kill: nothing was in flight"
    assert restarted["pid"] != pid_before and restarted["restarted"], "the actor was not restarted"
    # The restarted actor counts from zero, and every request was sent before the kill: what it
    # served are requests the dead one never answered, sent again by Ray.
    assert restarted["requests"] >= 1, restarted
    model = build(spec)
    for got, f, k in zip(served, batches, keys):
        np.testing.assert_array_equal(got, model.score(f, *k))


def test_bad_frames_fail_in_the_caller_with_the_library_message(local_ray):
    client = RewardClient(RewardSpec(family="stub", prompt="a dog walking"))
    with pytest.raises(ValueError, match="uint8"):
        client.score(np.zeros((2, 8, 8, 3), np.float32), [0, 0], [0, 1])
    with pytest.raises(ValueError, match="grayscale"):
        client.score(np.zeros((2, 8, 8), np.uint8), [0, 0], [0, 1])


def test_a_missing_model_is_one_clear_error_not_a_restart_loop(local_ray, tmp_path):
    from tadpol.errors import MissingModelError

    spec = RewardSpec(family="tadpol", prompt="a dog walking", model=str(tmp_path / "absent-sd"))
    client = RewardClient(spec)
    with pytest.raises(MissingModelError, match="does not exist"):
        client.score(_frames(2), [0, 0], [0, 1])
    (handle,) = client.handles
    pid_after_refusal = ray.get(handle.ping.remote(), timeout=60)
    with pytest.raises(MissingModelError, match="does not exist"):
        client.score(_frames(2), [0, 0], [0, 1])
    # The actor stays up and answers again; once the model exists, it loads and scores.
    from tadpol.rewards.tiny import write_tiny_model

    write_tiny_model("tiny-sd", tmp_path, seed=0)
    (tmp_path / "tiny-sd").rename(tmp_path / "absent-sd")
    rewards = client.score(_frames(2), [0, 0], [0, 1])
    np.testing.assert_array_equal(rewards, build(spec).score(_frames(2), [0, 0], [0, 1]))
    # One process answered every call (a restart is a new worker process), and it is the one Ray
    # first started: the actor was never restarted.
    stats = ray.get(handle.stats.remote(), timeout=60)
    assert stats["pid"] == pid_after_refusal, "the actor was restarted"
    assert not stats["restarted"], "Ray restarted the actor"


def test_a_pocket_models_service_is_named_by_its_weights_not_its_folder(tmp_path):
    # Each node of a cluster unpacks the job's working dir where it likes: the same committed
    # model at two paths must name one service, or a trial builds its own inside its placement group.
    import shutil

    from tadpol.rewards.pocket import committed_path

    here, there = committed_path("hopper", "frame"), tmp_path / "elsewhere" / "hopper-frame"
    shutil.copytree(here, there)
    spec = RewardSpec(family="tadpol", prompt="hopping forward", model=str(here), device="cpu")
    moved = RewardSpec(family="tadpol", prompt="hopping forward", model=str(there), device="cpu")
    other = RewardSpec(family="tadpol", prompt="hopping forward", model=str(committed_path("hopper", "pair")),
                       device="cpu")
    assert spec.resolved_model != moved.resolved_model
    assert service_name(spec) == service_name(moved) != service_name(other)
    assert spec.backbone_key == moved.backbone_key != other.backbone_key  # the service serves both


def test_study_services_lists_the_replicas_alive_and_stops_them(local_ray, capsys):
    # Detached services outlive the sweep that made them and keep their GPUs: `python -m study
    # services` shows them and `--stop` ends them (in-process here, on the local Ray). The pair
    # model's two replicas are those the replicas test left running, when it ran before this one
    # (a replica's start is several seconds of CPU); they count on from there.
    from ray.util import list_named_actors

    from study.__main__ import main
    from tadpol.service import ServiceOptions

    spec = _pair_spec()
    get_or_create(spec, ServiceOptions(replicas=2))
    names = [service_name(spec, 0), service_name(spec, 1)]
    others = [a["name"] for a in list_named_actors(all_namespaces=True)
              if a["name"].startswith("tadpol-reward") and a["name"] not in names]
    shutdown_services(others)
    client = RewardClient(spec)
    before = [s["frames"] for s in client.service_stats()]
    client.score(_frames(6, size=(32, 32)), *_keys(6))  # three whole episodes: 4 and 2 frames
    assert main(["services"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in lines] == names
    frames = [int(line.split(", ")[2].split()[0].replace(",", "")) for line in lines]
    scored = [after - earlier for after, earlier in zip(frames, before)]
    assert sorted(scored) == [2, 4]  # every frame scored once, each replica a share
    assert main(["services", "--stop"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[-1] == "stopped 2 reward service replica(s)"
    assert not [a for a in list_named_actors(all_namespaces=True) if a["name"].startswith("tadpol-reward")]
    assert main(["services"]) == 0 and capsys.readouterr().out == "no reward service is running\n"
