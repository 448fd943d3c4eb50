"""`python -m study run SWEEP.yaml [--profile P] [--service-replicas N] [--max-concurrent-trials N]`,
`python -m study table NAME [--profile P] [--from-trials]`, `python -m study plan SWEEP.yaml...
[--profile P] [--gpus N --card C] [--service-replicas N] [--out FILE]` (what a run would do and
cost, without running it), `python -m study figure3 [--profile P]` (the paper's Figure 3 view),
`python -m study services [--stop]` (the reward services on the cluster) and
`python -m study rehearse [--sweeps ...]` (the paper profile on a local multi-node cluster with
stand-in weights)."""

from __future__ import annotations

import sys
from pathlib import Path

from tadpol.errors import exit_status


def build_parser():
    """Every subcommand and its flags (the handlers below run them)."""
    from study.cost import CARDS, CPUS_PER_GPU, DEFAULT_CARD, DEFAULT_GPUS
    from tadpol.cli import Parser

    parser = Parser(prog="python -m study", description="The TADPol reproduction study.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    run = sub.add_parser("run", help="run a sweep (resumes: finished trials are not rerun)")
    run.add_argument("sweep", type=Path, help="a sweep file, e.g. sweeps/table1.yaml")
    run.add_argument("--wait-for-gpus", action="store_true",
                     help="start even if the cluster has fewer GPUs than the reward services "
                          "reserve (an autoscaling cluster that adds GPU nodes on demand)")
    table = sub.add_parser("table", help="aggregate a sweep's trials into results/<profile>/")
    table.add_argument("name", help="the sweep's name, e.g. table1")
    table.add_argument("--from-trials", action="store_true",
                       help="read the trials from results/<profile>/<name>_trials.csv (what an earlier "
                            "`table` wrote) instead of the run folders: remakes the .md and .csv where the "
                            "runs are not, and redraws the curves png from its csv; a random policy's row is "
                            "read from <name>_random_policy.json beside it (rolled out and recorded if absent)")
    plan = sub.add_parser("plan", help="what `run` would do: trials, reward services, resources, "
                                        "whether the weights are here, and its cost on a GPU "
                                        "cluster (runs nothing)")
    plan.add_argument("sweeps", type=Path, nargs="+", metavar="SWEEP",
                      help="sweep files, e.g. sweeps/table3.yaml (several: one report, totals on top)")
    plan.add_argument("--gpus", type=int, default=DEFAULT_GPUS,
                      help=f"GPUs in the cluster (default {DEFAULT_GPUS})")
    plan.add_argument("--card", default=DEFAULT_CARD,
                      help=f"the cluster's GPU: {', '.join(CARDS)} (default {DEFAULT_CARD})")
    plan.add_argument("--cpus", type=int, default=None,
                      help=f"CPUs in the cluster, for the trials (default {CPUS_PER_GPU} per GPU, "
                           f"{CPUS_PER_GPU} with none)")
    plan.add_argument("--out", type=Path, default=None,
                      help="also write the report there (markdown, written atomically)")
    rehearse = sub.add_parser("rehearse", help="the paper profile end to end on a local multi-node "
                                               "Ray cluster with stand-in weights (results/rehearsal/)")
    from study.rehearse import add_arguments

    add_arguments(rehearse)
    services = sub.add_parser("services", help="the reward services alive on the Ray cluster (they "
                                                "outlive a sweep and keep their GPUs); --stop ends them")
    services.add_argument("--stop", action="store_true", help="stop every reward service")
    fig3 = sub.add_parser("figure3", help="the paper's Figure 3: one Walker2d trajectory scored by "
                                          "CLIP-SimPol and by TADPol under several noise draws")
    fig3.add_argument("--steps", type=int, default=200, help="trajectory length")
    fig3.add_argument("--noise-seeds", type=int, nargs="+", default=[0, 1, 2])
    fig3.add_argument("--seed", type=int, default=0, help="rollout seed")
    for p in (run, table):
        p.add_argument("--seeds", type=int, nargs="+", default=None,
                       help="only these seeds of the sweep's grid (default: all)")
    for p in (run, table, plan, fig3):
        p.add_argument("--profile", default="local", help="local (default), paper or rehearsal")
    for p in (run, plan):
        p.add_argument("--service-replicas", type=int, default=None, metavar="N",
                       help="actors per reward service, each reserving the profile's service_gpus "
                            "(default: the profile's service_replicas; the numbers are the same)")
    run.add_argument("--max-concurrent-trials", type=int, default=None, metavar="N",
                     help="trials at once, at most (default: the profile's max_concurrent_trials; "
                          "the numbers are the same)")
    for p in (run, table, plan, fig3, rehearse):
        p.add_argument("--results", type=Path, default=None,
                       help="results folder (default: the repository's results/)")
    parser.set_defaults(results=None)  # `services` reads no results folder
    return parser


def _run(args, results: Path, command: str) -> None:
    from study.run import run_sweep

    run_sweep(args.sweep, args.profile, results, wait_for_gpus=args.wait_for_gpus,
              seeds=args.seeds, service_replicas=args.service_replicas,
              max_concurrent_trials=args.max_concurrent_trials)


def _table(args, results: Path, command: str) -> None:
    from study.tables import write_table

    path = write_table(args.name, args.profile, results, seeds=args.seeds, from_trials=args.from_trials,
                       command=command)
    print(path.read_text())
    print(f"wrote {path} and {path.with_suffix('.csv')}")


def _rehearse(args, results: Path, command: str) -> None:
    from study.rehearse import run_from_args

    run_from_args(args, results)


def _figure3(args, results: Path, command: str) -> None:
    from study.figure3 import figure3

    path = figure3(args.profile, results, steps=args.steps, noise_seeds=args.noise_seeds,
                   seed=args.seed, command=command)
    print(path.read_text())
    print(f"wrote {path}, {path.with_suffix('.csv')} and {path.with_suffix('.png')}")


def _services(args, results: Path, command: str) -> None:
    from study.run import services_command

    services_command(stop=args.stop)


def _plan(args, results: Path, command: str) -> None:
    from study.cost import Cluster
    from study.plan import plan as plan_text
    from study.plan import plans, write_plan

    cluster = Cluster.create(args.card, args.gpus, args.cpus)  # a bad card fails before any sweep
    text = plan_text(args.sweeps[0], args.profile, results, cluster, args.service_replicas) \
        if len(args.sweeps) == 1 else plans(args.sweeps, args.profile, results, cluster, args.service_replicas)
    print(text, end="")
    if args.out is not None:
        print(f"wrote {write_plan(args.out, text)}")


COMMANDS = {"run": _run, "table": _table, "rehearse": _rehearse, "figure3": _figure3, "services": _services,
            "plan": _plan}


def main(argv=None) -> int:
    parser = build_parser()

    def body():
        args = parser.parse_args(argv)
        handler = COMMANDS.get(args.command)
        if handler is None:
            parser.print_help()
            return 2
        from study.run import DEFAULT_RESULTS
        from study.tables import this_command

        command = this_command(sys.argv[1:] if argv is None else argv)  # what an output records remakes it
        handler(args, args.results or DEFAULT_RESULTS, command)
        return 0

    return exit_status(body, "study", interrupted="interrupted; run the same command again to resume")


if __name__ == "__main__":
    sys.exit(main())
