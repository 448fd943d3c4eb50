"""The paper profile rehearsed end to end on a local multi-node Ray cluster, before renting one.

    python -m study rehearse                     # every paper sweep (make rehearsal)
    python -m study rehearse --sweeps table1 --seeds 1   # a reduced form (the CI test)

What runs is the paper profile's own code path, as `ray job submit` on a GPU cluster runs it:

- the `rehearsal` profile (sweeps/profiles.yaml) is the paper profile with only its budget, frame
  size and TD-MPC preset changed (each change is the first line of every output);
- the paper's model ids resolve from a hub cache of stand-in weights (tadpol.rewards.stand_ins)
  through the loaders' normal offline lookup, with nothing changed but HF_HUB_CACHE;
- a Ray cluster of separate raylets on the loopback address: a head (no CPUs: the job drivers),
  GPU-advertising worker nodes and CPU worker nodes. The reward services reserve GPUs as on the
  real cluster, so Ray places them on the GPU nodes; those GPUs have no CUDA behind them, so each
  service says so in one line and scores on the CPU;
- each sweep is a job, submitted with the `ray job submit` command line, its results written to
  the one results folder; then the tables are made from them.

Afterwards it checks where things ran (every service on a GPU-advertising node, trials on more
than one node, every trial finished in the one results folder, every listening socket and every
address in the cluster's logs on 127.0.0.1) and writes results/rehearsal/README.md.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from study.sweep import SWEEPS_DIR, SweepError, load_sweep, profile_named, rehearsal_note

ROOT = Path(__file__).resolve().parent.parent
PROFILE = "rehearsal"
# Every sweep of the paper: Tables 1-3, the prompt study and the four ablations; Figure 3 is
# made from Table 2's trials.
PAPER_SWEEPS = ("table1", "table2", "table3", "prompts", "variance-penalty", "noise-level",
                "resampling", "aux-velocity")
FIGURE3_SWEEP = "table2"
# What a job's working dir leaves behind (the job writes to --results, an absolute path).
JOB_EXCLUDES = [".git", ".venv", "results", "__pycache__", "*.egg-info", ".wheels",
                ".cleanrl-deps", ".pytest_cache"]
IPV4 = re.compile(r"(?<![\d.])(\d{1,3}\.\d{1,3}\.\d{1,3}\.\d{1,3})(?::\d+)?(?![\d.])")


@dataclass(frozen=True)
class ClusterShape:
    """The rehearsal cluster: a head for the job drivers, then worker nodes (logical CPUs and
    GPUs, as Ray sees them: two physical cores can stand for more)."""

    gpu_nodes: int = 1
    gpus_per_node: int | None = None   # None: as many as the rehearsed sweeps' reward services reserve
    cpu_nodes: int = 1
    cpus_per_node: int = 2      # the paper profile's trial_cpus: one trial per worker at a time

    def describe(self) -> str:
        return (f"head (0 CPUs, job drivers) + {self.gpu_nodes} GPU node(s) ({self.cpus_per_node} "
                f"CPUs, {self.gpus_per_node} GPUs each, advertised) + {self.cpu_nodes} CPU node(s) "
                f"({self.cpus_per_node} CPUs each), all on 127.0.0.1")


class LoopbackCluster:
    """Separate raylets (Ray's own multi-node test cluster) bound to 127.0.0.1, with the dashboard
    and job server on the head."""

    def __init__(self, shape: ClusterShape, env: dict):
        self.shape, self.env = shape, env
        self.temp_dir = Path(tempfile.mkdtemp(prefix="tadpol-rh-", dir="/tmp"))  # short: sockets
        self.cluster = None
        self.gpu_node_ids: set[str] = set()
        self.node_ids: dict[str, str] = {}   # node id -> "head", "gpu-1", "cpu-1", ...

    def __enter__(self) -> LoopbackCluster:
        from tadpol.cluster import LOOPBACK, keep_loopback

        keep_loopback()
        os.environ.update(self.env)  # the nodes' processes inherit it (and the jobs, through them)
        from ray.cluster_utils import Cluster

        port = _free_port()
        # Every node's dashboard agent gets a free port of its own: at Ray's default (52365) it
        # collides with any other Ray instance on the machine, and the job server then submits to
        # the other instance's agent (whose job runs against the other cluster) or to none.
        self.cluster = Cluster(initialize_head=True, head_node_args=dict(
            node_ip_address=LOOPBACK, num_cpus=0, num_gpus=0, include_dashboard=True,
            dashboard_host=LOOPBACK, dashboard_port=port, dashboard_agent_listen_port=_free_port(),
            temp_dir=str(self.temp_dir)))
        self.dashboard = f"http://{LOOPBACK}:{port}"
        self.node_ids[self.cluster.head_node.node_id] = "head"
        workers = [(f"gpu-{i + 1}", self.shape.gpus_per_node) for i in range(self.shape.gpu_nodes)]
        workers += [(f"cpu-{i + 1}", 0) for i in range(self.shape.cpu_nodes)]
        for name, gpus in workers:
            # A temp dir of its own per node, as on separate machines: nodes sharing one would
            # share its runtime_resources/, and one node's clean-up of a job's working dir would
            # delete it under the job driver running on another.
            node = self.cluster.add_node(node_ip_address=LOOPBACK, num_cpus=self.shape.cpus_per_node,
                                         num_gpus=gpus, temp_dir=str(self.temp_dir / name),
                                         dashboard_agent_listen_port=_free_port())
            self.node_ids[node.node_id] = name
            if gpus:
                self.gpu_node_ids.add(node.node_id)
        self._wait_for_job_server()
        return self

    def _wait_for_job_server(self, timeout_s: float = 120) -> None:
        from ray.job_submission import JobSubmissionClient

        start = time.time()
        while True:
            try:
                JobSubmissionClient(self.dashboard).list_jobs()
                return
            except Exception:  # noqa: BLE001 - not up yet
                if time.time() - start > timeout_s:
                    raise SweepError(f"the rehearsal cluster's job server at {self.dashboard} did "
                                     f"not come up in {timeout_s:.0f} s") from None
                time.sleep(2)

    def listening(self) -> list[tuple[str, str, int]]:
        from tadpol.cluster import listening_addresses, ray_process_ids

        return listening_addresses(ray_process_ids(str(self.temp_dir)) | {os.getpid()})

    def dialed_addresses(self) -> set[str]:
        """Every IPv4 address named in the cluster's logs (drivers, workers, raylets, GCS)."""
        seen = set()
        for log in self.temp_dir.rglob("logs/*"):
            if log.is_file() and log.suffix in (".log", ".out", ".err", ".txt", ""):
                try:
                    seen.update(IPV4.findall(log.read_text(errors="replace")))
                except OSError:
                    continue
        return {ip for ip in seen if not ip.startswith("0.") and ip != "255.255.255.255"}

    def __exit__(self, *exc) -> None:
        if self.cluster is not None:
            self.cluster.shutdown()
        shutil.rmtree(self.temp_dir, ignore_errors=True)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class SweepOutcome:
    name: str
    planned: int
    finished: int = 0
    finished_before: int = 0   # finished by an earlier rehearsal: kept, not run again
    wall_s: float = 0.0
    job_status: str = "not run"
    services: dict = field(default_factory=dict)
    trial_nodes: dict = field(default_factory=dict)   # trial id -> node id
    device_notes: list = field(default_factory=list)
    tables: list = field(default_factory=list)


NO_AGENT_YET = "No available agent to submit job"
SUBMIT_ATTEMPTS, SUBMIT_RETRY_S = 6, 10.0


def submit(cluster: LoopbackCluster, sweep: str, results: Path, env: dict, extra: list[str],
           log: Path) -> tuple[int, float]:
    """`ray job submit` of `python -m study run` for one sweep; (exit code, wall seconds)."""
    # The job's driver is told its cluster's address: left to itself it joins the cluster the
    # machine's /tmp/ray/ray_current_cluster names, which any Ray instance started since on the
    # machine (another sweep, a test) has overwritten with its own.
    command = [str(Path(sys.executable).parent / "ray"), "job", "submit", "--address",
               cluster.dashboard, "--working-dir", str(ROOT), "--runtime-env-json",
               json.dumps({"env_vars": env, "excludes": JOB_EXCLUDES}), "--",
               "env", f"RAY_ADDRESS={cluster.cluster.address}",
               sys.executable, "-m", "study", "run", f"sweeps/{sweep}.yaml", "--profile", PROFILE,
               "--results", str(results), *extra]
    start = time.time()
    log.parent.mkdir(parents=True, exist_ok=True)
    for _attempt in range(SUBMIT_ATTEMPTS):
        with open(log, "w") as out:
            done = subprocess.run(command, stdout=out, stderr=subprocess.STDOUT, cwd=ROOT,
                                  env={**os.environ, **env})
        # The job server refuses a submission until a node's dashboard agent has registered with
        # it, which on a loaded machine can be a while after the cluster is up; the refused job
        # never started, so submitting it again is safe.
        if done.returncode == 0 or NO_AGENT_YET not in log.read_text(errors="replace"):
            break
        time.sleep(SUBMIT_RETRY_S)
    return done.returncode, time.time() - start


def _shown(path: Path) -> str:
    """A path as the commands record it: relative to the repository when inside it."""
    try:
        return str(Path(path).relative_to(ROOT))
    except ValueError:
        return str(path)


def _study(args: list[str], env: dict, log: Path) -> int:
    # A process of its own, not this one's `main`: huggingface_hub reads HF_HUB_CACHE once, at
    # import, so only a fresh process finds the stand-ins' markers in the rehearsal's hub cache
    # (the outputs would name the models without "stand-in at").
    with open(log, "a") as out:
        return subprocess.run([sys.executable, "-m", "study", *args], stdout=out,
                              stderr=subprocess.STDOUT, cwd=ROOT, env={**os.environ, **env}).returncode


def rehearse(sweeps=PAPER_SWEEPS, results: Path | None = None, shape: ClusterShape = ClusterShape(),
             seeds: list[int] | None = None, figure3: bool = True, log=print) -> Path:
    """Run the rehearsal; returns the README it wrote. Raises SweepError when a check fails
    (after writing the README, which says which)."""
    from study.run import DEFAULT_RESULTS
    from tadpol.cluster import LOOPBACK_ENV
    from tadpol.io import write_text
    from tadpol.rewards.stand_ins import write_stand_in_cache

    results = Path(results or DEFAULT_RESULTS).resolve()
    profile = profile_named(PROFILE)
    planned, shape = _plan(sweeps, seeds, shape, profile)
    out_dir = results / PROFILE
    scratch = out_dir / "_scratch"
    hub_cache = scratch / "hub"
    started = time.time()
    log(rehearsal_note(profile))
    log(f"stand-in weights -> {hub_cache}")
    stand_ins = write_stand_in_cache(hub_cache)
    env = {"HF_HUB_CACHE": str(hub_cache), "TADPOL_CACHE": str(scratch / "cache"),
           "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "OMP_NUM_THREADS": "1"}
    env.update(LOOPBACK_ENV)  # the job drivers dial 127.0.0.1 as given
    seed_args = ["--seeds", *map(str, seeds)] if seeds else []
    with LoopbackCluster(shape, env) as cluster:
        log(f"cluster: {shape.describe()}; dashboard and job server {cluster.dashboard}")
        outcomes = [_submit_sweep(cluster, name, *planned[name], results, profile, env, seed_args,
                                  scratch / "logs" / f"{name}.log", log) for name in sweeps]
        listening = cluster.listening()
        dialed = cluster.dialed_addresses()
        node_names, gpu_nodes = remember_nodes(scratch / NODES_FILE, cluster)
    _make_tables(outcomes, results, env, seed_args, figure3, scratch / "logs" / "tables.log")
    checks = _checks(outcomes, listening, dialed, gpu_nodes, set(node_names))
    readme = out_dir / "README.md"
    write_text(readme, _readme(profile, shape, outcomes, stand_ins, hub_cache, node_names, gpu_nodes,
                               listening, dialed, checks, time.time() - started, seeds))
    log(f"wrote {readme}")
    failed = [c for c, ok in checks if not ok]
    if failed:
        raise SweepError(f"rehearsal: {len(failed)} check(s) failed: {'; '.join(failed)} "
                         f"(see {readme})")
    return readme


def _plan(sweeps, seeds, shape: ClusterShape, profile) -> tuple[dict, ClusterShape]:
    """Every sweep and its trials, validated before anything starts (bad seeds or settings: one line),
    and the cluster shape with GPUs enough for every reward service at once: the services outlive
    their sweep (one per model, shared by every later job), so a cluster that could not hold all
    of them would leave a later sweep's services waiting for GPUs forever."""
    from study.run import select_seeds, service_specs, settings_for

    planned = {}
    for name in sweeps:
        sweep = load_sweep(SWEEPS_DIR / f"{name}.yaml")
        planned[name] = sweep, select_seeds(sweep.trials(profile), seeds)
        for trial in planned[name][1]:
            settings_for(trial, profile)
    services = service_specs([t for _, trials in planned.values() for t in trials], profile)
    needed = len(services) * profile.service_gpus
    if shape.gpus_per_node is None:  # enough for every service at once, spread over the GPU nodes
        shape = dataclasses.replace(shape, gpus_per_node=max(1, math.ceil(needed / shape.gpu_nodes)))
    if needed > shape.gpu_nodes * shape.gpus_per_node:
        raise SweepError(f"the rehearsal's {len(services)} reward services reserve {needed:g} GPUs; "
                         f"the cluster shape advertises {shape.gpu_nodes * shape.gpus_per_node} "
                         "(give more --gpus-per-node or --gpu-nodes)")
    return planned, shape


def _submit_sweep(cluster, name: str, sweep, trials, results: Path, profile, env: dict, seed_args: list[str],
                  job_log: Path, log) -> SweepOutcome:
    """One sweep as a `ray job submit` to the cluster, and what it left: its trials finished, its
    reward services and the node each trial ran on."""
    from study.run import runs_dir, trial_run_dir

    outcome = SweepOutcome(name, planned=len(trials))
    outcome.finished_before = _finished(results, profile, trials)
    log(f"[{name}] ray job submit: {len(trials)} trials")
    code, outcome.wall_s = submit(cluster, name, results, env, seed_args, job_log)
    outcome.job_status = "succeeded" if code == 0 else f"failed (exit {code})"
    outcome.finished = _finished(results, profile, trials)
    services = runs_dir(results, profile, sweep.name) / "services.json"
    outcome.services = json.loads(services.read_text()) if services.exists() else {}
    outcome.device_notes = sorted({s["device_note"] for s in outcome.services.values()
                                   if s.get("device_note")})
    for t in trials:
        node = trial_run_dir(results, profile, t) / "node.json"
        if node.exists():
            outcome.trial_nodes[t.trial_id] = json.loads(node.read_text())["node_id"]
    log(f"[{name}] {outcome.job_status}: {outcome.finished}/{outcome.planned} trials "
        f"finished, {outcome.wall_s:.0f} s")
    return outcome


def _make_tables(outcomes: list[SweepOutcome], results: Path, env: dict, seed_args: list[str], figure3: bool,
                 tables_log: Path) -> None:
    """Each sweep's table from the trials it finished (and Figure 3 after its sweep), as
    `python -m study table` makes them; each file made is listed in its sweep's outcome."""
    for outcome in outcomes:
        if outcome.finished:
            code = _study(["table", outcome.name, "--profile", PROFILE, "--results",
                           _shown(results), *seed_args], env, tables_log)
            if code == 0:
                outcome.tables.append(f"{outcome.name}.md")
    if figure3 and any(o.name == FIGURE3_SWEEP and o.finished for o in outcomes):
        if _study(["figure3", "--profile", PROFILE, "--results", _shown(results)], env,
                  tables_log) == 0:
            next(o for o in outcomes if o.name == FIGURE3_SWEEP).tables.append("figure3.md")


def _finished(results: Path, profile, trials) -> int:
    """How many of the trials have finished runs in `results`."""
    from study.run import is_finished, trial_run_dir

    return sum(is_finished(trial_run_dir(results, profile, t)) for t in trials)


# Every cluster's nodes, by id, kept beside the runs (both outlive a cluster): a sweep whose trials
# all finished in an earlier rehearsal reports nodes of that rehearsal's cluster.
NODES_FILE = "nodes.json"


def remember_nodes(path: Path, cluster) -> tuple[dict[str, str], set[str]]:
    """Add this cluster's nodes to the ledger at `path`; (node id -> name, GPU-advertising ids)
    over every cluster the ledger knows. Nodes of earlier clusters are named so."""
    from tadpol.io import write_json

    ledger = json.loads(path.read_text()) if path.exists() else {}
    for node_id, name in cluster.node_ids.items():
        ledger[node_id] = {"name": name, "gpu": node_id in cluster.gpu_node_ids}
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(path, ledger)
    names = {node_id: entry["name"] if node_id in cluster.node_ids else f"{entry['name']}, an earlier cluster"
             for node_id, entry in ledger.items()}
    return names, {node_id for node_id, entry in ledger.items() if entry["gpu"]}


def _checks(outcomes, listening, dialed, gpu_nodes, known_nodes) -> list[tuple[str, bool]]:
    from tadpol.cluster import is_loopback_ip

    service_nodes = {s.get("node_id") for o in outcomes for s in o.services.values()}
    # A service records the GPUs Ray reserved for it, which only a GPU-advertising node can give:
    # that holds for the services of an earlier cluster whose nodes no ledger knows.
    reserved = all(s.get("gpu_ids") for o in outcomes for s in o.services.values())
    trial_nodes = {n for o in outcomes for n in o.trial_nodes.values()}
    exposed = [f"{name} {ip}:{port}" for name, ip, port in listening if not is_loopback_ip(ip)]
    foreign = sorted(ip for ip in dialed if not ip.startswith("127."))
    return [
        ("every job succeeded", all(o.job_status == "succeeded" for o in outcomes)),
        ("every planned trial finished, in the one results folder",
         all(o.finished == o.planned for o in outcomes)),
        ("every reward service ran on a GPU-advertising node (a GPU reserved for each)",
         bool(service_nodes) and reserved and not (service_nodes & known_nodes - gpu_nodes)),
        ("trials ran on more than one node", len(trial_nodes) > 1),
        ("every listening socket of the cluster is on 127.0.0.1"
         + (f" (not: {', '.join(exposed)})" if exposed else ""), bool(listening) and not exposed),
        ("every address in the cluster's logs is 127.0.0.1"
         + (f" (also: {', '.join(foreign)})" if foreign else ""), not foreign),
    ]


def _readme(profile, shape, outcomes, stand_ins, hub_cache, node_names, gpu_nodes, listening,
            dialed, checks, wall_s, seeds) -> str:
    from study.run import reward_spec_for
    from study.tables import describe_machine
    from tadpol.rewards.profiles import describe_model

    def node(node_id, service=None):
        if not node_id:
            return "?"
        if node_id not in node_names:  # a cluster from before the ledger: its service knows its GPUs
            return f"{node_id[:8]}, an earlier cluster" + (
                " (GPU-advertising)" if service and service.get("gpu_ids") else "")
        kind = "GPU-advertising" if node_id in gpu_nodes else "no GPU"
        return f"{node_names[node_id]} ({kind})"

    lines = [f"> **{rehearsal_note(profile)}**", "",
             "# Rehearsal of the paper profile", "",
             "Made by `python -m study rehearse"
             + (f" --sweeps {' '.join(o.name for o in outcomes)}" if seeds else "")
             + (f" --seeds {' '.join(map(str, seeds))}" if seeds else "")
             + f"` in {wall_s / 60:.1f} min on {describe_machine()}"
             + (f"; a REDUCED rehearsal: seeds {seeds} only" if seeds else "") + ".", "",
             f"- cluster: {shape.describe()}; each sweep submitted with `ray job submit` "
             "(`python -m study run SWEEP --profile rehearsal`)",
             "- stand-in weights: a hub cache laid out as a real download lays it "
             "(`models--ORG--NAME/snapshots/REV/`), found through the loaders' normal offline "
             "lookup with HF_HUB_CACHE set to it:", ""]
    lines += [f"  - `{model}` -> `{Path(path).relative_to(hub_cache)}`" for model, path in stand_ins.items()]
    lines += ["", "## Checks", ""]
    lines += [f"- [{'x' if ok else ' '}] {text}" for text, ok in checks]
    lines += ["", "## Sweeps", "",
              "| sweep | trials planned | finished | of which before this run | job | wall time of this "
              "run's job | trials per node | reward services (node) | models (resolved from) | outputs |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for o in outcomes:
        per_node: dict[str, int] = {}
        for n in o.trial_nodes.values():
            per_node[node(n)] = per_node.get(node(n), 0) + 1
        services = "; ".join(f"{s['family']} on {node(s.get('node_id'), s)}"
                             for s in o.services.values()) or "none"
        # As the job's driver described them (it ran with the stand-in cache as its hub
        # cache), then the rewards scored in the env runners (no service, no weights).
        models = {s["describes_as"] for s in o.services.values() if s.get("describes_as")}
        sweep = load_sweep(SWEEPS_DIR / f"{o.name}.yaml")
        models |= {describe_model(spec) for spec in map(lambda t: reward_spec_for(t, profile),
                                                        sweep.trials(profile))
                   if spec is not None and spec.input_kind != "frames"}
        models = sorted(models)
        lines.append(f"| {o.name} | {o.planned} | {o.finished} | {o.finished_before} | {o.job_status} | "
                     f"{o.wall_s:.0f} s | "
                     + ", ".join(f"{k}: {v}" for k, v in sorted(per_node.items())) + f" | {services} | "
                     + ("; ".join(models) or "ground truth only") + " | "
                     + ", ".join(f"[{t}]({t})" for t in o.tables) + " |")
    notes = sorted({n for o in outcomes for n in o.device_notes})
    if notes:
        lines += ["", "What the services said about their GPUs (one line each, in their logs and "
                  "the job's output):", ""] + [f"- {n}" for n in notes]
    lines += ["", "## Addresses", "",
              f"- listening sockets of the cluster's processes: {len(listening)}, on "
              + ", ".join(sorted({ip for _, ip, _ in listening})),
              "- IPv4 addresses named in the cluster's logs: " + (", ".join(sorted(dialed)) or "none"),
              ""]
    return "\n".join(lines)


def add_arguments(parser) -> None:
    d = ClusterShape()
    parser.add_argument("--sweeps", nargs="+", default=list(PAPER_SWEEPS), metavar="SWEEP",
                        help=f"sweep names (default: every paper sweep: {', '.join(PAPER_SWEEPS)})")
    parser.add_argument("--seeds", type=int, nargs="+", default=None,
                        help="a reduced rehearsal: only these seeds of each sweep's paper grid")
    parser.add_argument("--gpu-nodes", type=int, default=d.gpu_nodes)
    parser.add_argument("--gpus-per-node", type=int, default=d.gpus_per_node,
                        help="GPUs each GPU node advertises to Ray (default: enough for one per reward "
                        "service of the rehearsed sweeps)")
    parser.add_argument("--cpu-nodes", type=int, default=d.cpu_nodes)
    parser.add_argument("--cpus-per-node", type=int, default=d.cpus_per_node,
                        help="CPUs each worker node advertises to Ray")
    parser.add_argument("--no-figure3", action="store_true", help="skip Figure 3")


def run_from_args(args, results: Path) -> Path:
    known = {p.stem for p in SWEEPS_DIR.glob("*.yaml")} - {"profiles"}
    unknown = [s for s in args.sweeps if s not in known]
    if unknown:
        raise SweepError(f"unknown sweep(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    if (args.gpu_nodes < 1 or (args.gpus_per_node is not None and args.gpus_per_node < 1)
            or args.cpu_nodes < 0 or args.cpus_per_node < 1):
        raise SweepError("a rehearsal cluster needs at least one GPU node with a GPU, and CPUs on "
                         "every worker node")
    shape = ClusterShape(args.gpu_nodes, args.gpus_per_node, args.cpu_nodes, args.cpus_per_node)
    return rehearse(args.sweeps, results, shape, seeds=args.seeds, figure3=not args.no_figure3)
