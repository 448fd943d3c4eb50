"""The reward service: one named Ray actor per reward model (backbone), shared by everyone.

Every env runner and Tune trial that scores with the same weights (`RewardSpec.backbone_key`)
finds the same actor by name, whatever its prompt, noise level or kappa, so a sweep over five
prompts and three noise levels loads the UNet once. Requests carry their spec; the actor keeps
one RewardModel per spec (prompt embeddings computed once) on the shared backbone, and scores all
the requests waiting at that moment in shared forward batches (`Backbone.score_many`), so one
batch may mix rows of several trials, prompts and noise levels.

Why a plain actor and not Ray Serve: measured on a 2-core cloud VM (Ray 2.60, 64^2 frames, a
model that costs nothing), a plain named actor answered a batch-1 call in 2.5 ms against 13.5 ms
for a Serve deployment handle, and both moved ~11.8k frames/s at fragment-sized batches;
`benchmarks/reward_service.py` measures ours. What Serve would add (coalescing, restarts,
replicas) is small here: coalescing is the queue below, restarts are Ray's own actor
fault tolerance (`max_restarts=-1`, `max_task_retries=-1`: a dead actor is restarted and the
calls in flight are retried), replicas are N actors of one name prefix.

Fault tolerance is exact, not approximate: the source noise is a pure function of
(seed, episode id, step), so a restarted actor gives the same numbers for a retried request.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import itertools
import json
import os
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from tadpol.rewards.spec import RewardSpec

NAMESPACE = "tadpol"
NAME_PREFIX = "tadpol-reward"


def service_name(spec: RewardSpec, replica: int = 0) -> str:
    """The actor name for the weights `spec` scores with: stable across processes and runs.

    Built from the device and dtype as written in the spec ('auto' stays 'auto'), not as
    resolved here: a CPU-only driver and a GPU env runner must find the same actor, which
    resolves 'auto' where it runs.
    """
    identity = [spec.family_group, spec.model_identity, spec.dtype, spec.device]
    digest = hashlib.sha1(json.dumps(identity).encode()).hexdigest()[:12]
    return f"{NAME_PREFIX}-{spec.family_group}-{digest}-{replica}"


@dataclass(frozen=True)
class ServiceOptions:
    """How a reward service is placed and how it batches."""

    replicas: int = 1
    # Rows per forward chunk; None: the family's default (DEFAULT_MAX_BATCH).
    max_batch: int | None = None
    # Resources the actor reserves. No CPUs by default, so on a 2-core laptop the service never
    # keeps a trial pending. num_gpus None: one GPU when the cluster has one and the spec does not
    # ask for the CPU (Ray hides GPUs from actors that reserve none).
    num_cpus: float = 0.0
    num_gpus: float | None = None


class RewardServiceActor:
    """The actor's body (wrapped with ray.remote in `_actor_class`). Async: calls queue up
    while a batch computes on a worker thread, and the next batch takes everything waiting."""

    def __init__(self, backbone_spec: dict, max_batch: int | None):
        self._backbone_spec = RewardSpec.from_dict(backbone_spec)
        self._max_batch = max_batch
        self._backbone = None
        self._load_error = None
        self._load()
        self._models: dict[RewardSpec, object] = {}
        self._pending: deque = deque()
        self._wakeup: asyncio.Event | None = None
        self._worker_task = None
        self._lock = threading.Lock()
        self._started = time.time()
        self._frames = 0
        self._busy_s = 0.0
        self._batches: deque = deque(maxlen=1000)  # rows per forward call, most recent
        self._requests = 0
        self._forward_calls = 0  # one per coalesced batch (each split in max_batch chunks)
        self._placement = _placement()
        if self._placement["device_note"]:
            print(self._placement["device_note"], flush=True)  # the actor's log: one line

    def _load(self):
        """Load the weights, or keep the one-line reason they cannot be loaded (a missing model).

        A constructor that raised would make Ray restart the actor forever (max_restarts=-1);
        instead the actor stays up and every request gets the reason, until a retry succeeds
        (e.g. after the folder was written).
        """
        from tadpol.rewards import load_backbone

        if self._backbone is None:
            try:
                self._backbone = load_backbone(self._backbone_spec, self._max_batch)
            except ValueError as error:  # TadpolError / MissingModelError
                self._load_error = error
        return self._backbone

    def _model(self, spec: RewardSpec):
        from tadpol.rewards import build

        model = self._models.get(spec)
        if model is None:
            model = self._models[spec] = build(spec, self._backbone)
        return model

    async def score(self, spec_dict: dict, frames, episode_ids, steps) -> np.ndarray:
        spec = RewardSpec.from_dict(spec_dict)
        if self._backbone is None and await asyncio.to_thread(self._load) is None:
            raise self._load_error
        loop = asyncio.get_running_loop()
        if self._wakeup is None:
            self._wakeup = asyncio.Event()
            self._worker_task = loop.create_task(self._batch_loop())
        done = loop.create_future()
        self._pending.append((spec, frames, episode_ids, steps, done))
        self._wakeup.set()
        return await done

    async def _batch_loop(self):
        while True:
            await self._wakeup.wait()
            self._wakeup.clear()
            while self._pending:
                batch = list(self._pending)
                self._pending.clear()
                await asyncio.to_thread(self._score_batch, batch)

    def _score_batch(self, batch) -> None:
        # Errors are per request: one bad request (a refused frame shape) fails alone.
        good, requests = [], []
        for spec, frames, episode_ids, steps, done in batch:
            try:
                model = self._model(spec)
                requests.append(self._backbone.check(model, frames, episode_ids, steps))
                good.append(done)
            except Exception as error:  # noqa: BLE001 - handed to the caller, who raises it
                done.get_loop().call_soon_threadsafe(_settle, done, None, error)
        if not requests:
            return
        start = time.perf_counter()
        try:
            raw = self._backbone.forward(requests)
            results = [np.asarray(r.model.finish(x), dtype=np.float32)
                       for r, x in zip(requests, raw)]
        except Exception as error:  # noqa: BLE001
            for done in good:
                done.get_loop().call_soon_threadsafe(_settle, done, None, error)
            return
        elapsed = time.perf_counter() - start
        rows = sum(r.size for r in requests)
        with self._lock:
            self._busy_s += elapsed
            self._frames += rows
            self._requests += len(requests)
            self._forward_calls += 1
            self._batches.append(rows)
        for done, result in zip(good, results):
            done.get_loop().call_soon_threadsafe(_settle, done, result, None)

    def stats(self) -> dict:
        import ray

        # False until Ray restarts the actor (a crash, a kill): then every later incarnation says True.
        restarted = ray.get_runtime_context().was_current_actor_reconstructed
        with self._lock:
            batches = list(self._batches)
            return {
                "frames": self._frames,
                "requests": self._requests,
                "forward_calls": self._forward_calls,
                "busy_s": self._busy_s,
                "uptime_s": time.time() - self._started,
                "frames_per_s_busy": self._frames / self._busy_s if self._busy_s else 0.0,
                "mean_batch": float(np.mean(batches)) if batches else 0.0,
                "max_batch_seen": max(batches) if batches else 0,
                # Rows of each of the last forward passes, oldest first: which requests shared one.
                "recent_batch_rows": batches[-16:],
                "prompts_cached": len(self._models),
                "pid": os.getpid(),
                "restarted": restarted,
                **self._placement,
            }

    def ping(self) -> int:
        return os.getpid()


def _placement() -> dict:
    """Where this service runs: its node, the GPUs Ray gave it, the device it scores on, and a
    one-line note when Ray gave it a GPU that has no CUDA behind it (a node that advertises GPUs
    it does not have, as the rehearsal's does; or a broken driver): it then scores on the CPU,
    and says so rather than running slowly in silence."""
    import ray

    gpu_ids = [str(g) for g in ray.get_gpu_ids()]
    # Ray hides the GPUs from an actor that reserves none, so without one (and without torch
    # loaded by the model) the answer is no: a model that scores without torch (the stub) does not
    # import it to ask, which would be most of the service's start (about 3 s of CPU).
    cuda = False
    if gpu_ids or "torch" in sys.modules:
        import torch

        cuda = torch.cuda.is_available()
    note = None
    if gpu_ids and not cuda:
        note = (f"reward service on node {ray.get_runtime_context().get_node_id()[:12]}: Ray "
                f"reserved GPU {', '.join(gpu_ids)} for it but CUDA is not available here; "
                "scoring on the CPU")
    return {"node_id": ray.get_runtime_context().get_node_id(), "gpu_ids": gpu_ids,
            "cuda": cuda, "device_note": note}


def _settle(future, result, error):
    if future.done():
        return
    if error is not None:
        future.set_exception(error)
    else:
        future.set_result(result)


_ACTOR_CLASS = None


def _actor_class():
    global _ACTOR_CLASS
    if _ACTOR_CLASS is None:
        import ray

        # max_restarts / max_task_retries: a crashed service is restarted and the calls that
        # were in flight are sent again; max_concurrency lets calls queue while a batch runs.
        _ACTOR_CLASS = ray.remote(max_restarts=-1, max_task_retries=-1, max_concurrency=1000)(
            RewardServiceActor)
    return _ACTOR_CLASS


def get_or_create(spec: RewardSpec, options: ServiceOptions = ServiceOptions()) -> list:
    """Handles of the service replicas for `spec`'s weights, creating any that do not exist.

    Actors are detached, so they outlive the trial or runner that happened to create them and
    are shared by every later one, other sweeps' drivers on the same cluster included (a later
    client finds every replica that exists by name, `further_replicas`). `shutdown_services()`
    or the end of the Ray cluster removes them; a local `study run` starts its own Ray, which
    ends with it.
    """
    import ray

    handles = []
    backbone_spec = spec.to_dict()
    num_gpus = options.num_gpus
    if num_gpus is None:
        wants_gpu = spec.family_group != "stub" and spec.device != "cpu"
        num_gpus = 1 if wants_gpu and ray.cluster_resources().get("GPU", 0) >= 1 else 0
    for replica in range(options.replicas):
        handle = _actor_class().options(
            name=service_name(spec, replica), namespace=NAMESPACE, get_if_exists=True,
            lifetime="detached", num_cpus=options.num_cpus, num_gpus=num_gpus,
        ).remote(backbone_spec, options.max_batch)
        handles.append(handle)
    return handles


def further_replicas(spec: RewardSpec, start: int) -> list:
    """Handles of the replicas of `spec`'s service numbered `start` and up that exist (a sweep's
    driver creates as many as its profile says; a trial's client finds them by name)."""
    import ray

    handles = []
    while True:
        try:
            handles.append(ray.get_actor(service_name(spec, start + len(handles)), namespace=NAMESPACE))
        except ValueError:  # no actor of that name
            return handles


def episode_requests(episode_ids: np.ndarray, parts: int, max_rows: int) -> list[np.ndarray]:
    """The rows of each request one scoring call is sent as (row indices, ascending): whole
    episodes only, since a pair or video model reads a frame's predecessors from its own request
    (an episode cut in two scores differently); at least `parts` requests when there are as many
    episodes, so every replica gets a share; about max_rows rows at most each, unless one
    episode is longer. Episodes go, longest first, to the request with the fewest rows so far."""
    ids = np.asarray(episode_ids)
    n = len(ids)
    if n == 0:
        return []
    bins = max(1, parts, -(-n // max_rows))
    if bins == 1:  # one replica, a call that fits one request: the call as it came
        return [np.arange(n)]
    _, first, inverse = np.unique(ids, return_index=True, return_inverse=True)
    sizes = np.bincount(inverse)
    members: list[list[int]] = [[] for _ in range(bins)]
    loads = np.zeros(bins, dtype=np.int64)
    for episode in sorted(range(len(sizes)), key=lambda e: (-sizes[e], first[e])):
        k = int(np.argmin(loads))
        members[k].append(episode)
        loads[k] += sizes[episode]
    return [np.flatnonzero(np.isin(inverse, m)) for m in members if m]


def _service_names() -> list[str]:
    from ray.util import list_named_actors

    return [entry["name"] for entry in list_named_actors(all_namespaces=True)
            if entry.get("namespace") == NAMESPACE and entry["name"].startswith(NAME_PREFIX)]


def services_running() -> list[str]:
    """One line per reward service replica alive in the cluster: its name, node, the GPUs Ray
    reserved for it and what it has scored. Services are detached: they outlive the sweep that
    made them (a later sweep with the same weights shares them) and hold their GPUs until
    `shutdown_services()` or the end of the cluster."""
    import ray

    lines = []
    for name in sorted(_service_names()):
        try:
            stats = ray.get(ray.get_actor(name, namespace=NAMESPACE).stats.remote(), timeout=60)
        except (ValueError, ray.exceptions.RayError) as error:  # gone, or dying, since listed
            lines.append(f"{name}: no answer ({type(error).__name__})")
            continue
        lines.append(f"{name}: node {stats['node_id'][:12]}, GPUs [{', '.join(stats['gpu_ids'])}], "
                     f"{stats['frames']:,} frames in {stats['requests']:,} requests, up {stats['uptime_s']:.0f} s")
    return lines


def shutdown_services(names: list[str] | None = None, timeout_s: float = 30.0) -> int:
    """Kill the reward services named (default: every one in the cluster) and wait (up to
    `timeout_s`) until their names are free, so that a service created right after is a new
    actor, not a dying one found by name; returns how many there were."""
    import ray

    running = _service_names()
    names = running if names is None else [n for n in names if n in running]
    for name in names:
        with contextlib.suppress(ValueError):  # gone already
            ray.kill(ray.get_actor(name, namespace=NAMESPACE), no_restart=True)
    deadline = time.monotonic() + timeout_s
    while set(names) & set(_service_names()) and time.monotonic() < deadline:
        time.sleep(0.1)
    return len(names)


_LOCAL_BACKBONES: dict = {}


def local_backbone(spec: RewardSpec):
    """This process's backbone for `spec`'s weights, loaded once (the in-process twin of the
    service: several in-process clients with one model share its weights)."""
    from tadpol.rewards import load_backbone

    backbone = _LOCAL_BACKBONES.get(spec.backbone_key)
    if backbone is None:
        backbone = _LOCAL_BACKBONES[spec.backbone_key] = load_backbone(spec)
    return backbone


class RewardClient:
    """Scores frames for one RewardSpec: through the shared service, or in-process.

    `score(frames, episode_ids, steps) -> float32 [B]` is the same call either way, so the
    relabelling code, the CLI and the tests do not care where the model runs. Through the service,
    a call goes out as requests of whole episodes (`episode_requests`): one per replica of the
    service at least (every replica a driver made, found by name), each of about `request_rows`
    rows at most, so a replica set shares one fragment's work and scores it as one actor would.
    """

    def __init__(self, spec: RewardSpec, use_service: bool = True,
                 options: ServiceOptions = ServiceOptions(), request_rows: int = 4096):
        self.spec = spec
        self.use_service = use_service
        self.options = options
        self.request_rows = request_rows
        self._spec_dict = spec.to_dict()
        self._handles = None
        self._local = None
        self._round_robin = itertools.count()
        self.frames = 0
        self.seconds = 0.0

    @property
    def handles(self) -> list:
        """The service replicas' actor handles (created on first use)."""
        self._ensure()
        return self._handles

    @property
    def local_model(self):
        """The in-process RewardModel (use_service=False only)."""
        if self.use_service:
            raise ValueError("this client scores through the service; it has no local model")
        self._ensure()
        return self._local

    def _ensure(self):
        if self.use_service:
            if self._handles is None:
                handles = get_or_create(self.spec, self.options)
                self._handles = handles + further_replicas(self.spec, len(handles))
        elif self._local is None:
            from tadpol.rewards import build

            self._local = build(self.spec, local_backbone(self.spec))

    def score(self, frames, episode_ids, steps) -> np.ndarray:
        from tadpol.rewards.frames import check_frames
        from tadpol.rewards.noise import as_keys

        # Checked here, before anything is sent: bad input fails in the caller's process with
        # the library's one-line message, not as a remote traceback.
        frames = check_frames(frames)
        episode_ids, steps = as_keys(episode_ids, steps, batch=frames.shape[0])
        self._ensure()
        start = time.perf_counter()
        if not self.use_service:
            rewards = self._local.score(frames, episode_ids, steps)
        else:
            import ray

            requests = episode_requests(episode_ids, len(self._handles), self.request_rows)
            whole = len(requests) == 1  # the call as it came: no copies
            refs = [
                self._handles[next(self._round_robin) % len(self._handles)].score.remote(
                    self._spec_dict, *((frames, episode_ids, steps) if whole
                                       else (frames[rows], episode_ids[rows], steps[rows])))
                for rows in requests
            ]
            try:
                rewards = np.empty(len(frames), dtype=np.float32)
                for rows, scores in zip(requests, ray.get(refs)):
                    rewards[rows] = scores
            except ray.exceptions.RayTaskError as error:
                # The service's own one-line refusal (e.g. a missing model), not a traceback.
                if isinstance(error.cause, ValueError):
                    raise error.cause from None
                raise
        self.seconds += time.perf_counter() - start
        self.frames += len(rewards)
        return rewards

    @property
    def frames_per_second(self) -> float:
        """Frames scored per second of this client's waiting (what training metrics show)."""
        return self.frames / self.seconds if self.seconds else 0.0

    def service_stats(self) -> list[dict]:
        if not self.use_service:
            return []
        import ray

        self._ensure()
        return ray.get([h.stats.remote() for h in self._handles])
