"""`python -m study run SWEEP.yaml [--profile P]`, `python -m study table NAME [--profile P]` and
`python -m study plan SWEEP.yaml [--profile P]` (what a run would do, without running it) and
`python -m study figure3 [--profile P]` (the paper's Figure 3 view)."""

from __future__ import annotations

import sys
from pathlib import Path

from tadpol.errors import TadpolError


def main(argv=None) -> int:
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
    plan = sub.add_parser("plan", help="what `run` would do: trials, reward services, resources, "
                                        "whether the weights are here (runs nothing)")
    plan.add_argument("sweep", type=Path, help="a sweep file, e.g. sweeps/table3.yaml")
    fig3 = sub.add_parser("figure3", help="the paper's Figure 3: one Walker2d trajectory scored by "
                                          "CLIP-SimPol and by TADPol under several noise draws")
    fig3.add_argument("--steps", type=int, default=200, help="trajectory length")
    fig3.add_argument("--noise-seeds", type=int, nargs="+", default=[0, 1, 2])
    fig3.add_argument("--seed", type=int, default=0, help="rollout seed")
    for p in (run, table, plan, fig3):
        p.add_argument("--profile", default="local", help="local (default) or paper")
        p.add_argument("--results", type=Path, default=None,
                       help="results folder (default: the repository's results/)")
    try:
        args = parser.parse_args(argv)
        from study.run import DEFAULT_RESULTS

        results = args.results or DEFAULT_RESULTS
        if args.command == "run":
            from study.run import run_sweep

            run_sweep(args.sweep, args.profile, results, wait_for_gpus=args.wait_for_gpus)
        elif args.command == "table":
            from study.tables import write_table

            path = write_table(args.name, args.profile, results)
            print(path.read_text())
            print(f"wrote {path} and {path.with_suffix('.csv')}")
        elif args.command == "figure3":
            from study.figure3 import figure3

            path = figure3(args.profile, results, steps=args.steps, noise_seeds=args.noise_seeds,
                           seed=args.seed)
            print(path.read_text())
            print(f"wrote {path}, {path.with_suffix('.csv')} and {path.with_suffix('.png')}")
        elif args.command == "plan":
            from study.plan import plan as plan_text

            print(plan_text(args.sweep, args.profile, results), end="")
        else:
            parser.print_help()
            return 2
        return 0
    except (TadpolError, FileNotFoundError) as error:
        print(f"study: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("study: interrupted; run the same command again to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
