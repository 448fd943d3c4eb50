"""`python -m study run SWEEP.yaml [--profile P]`, `python -m study table NAME [--profile P]` and
`python -m study plan SWEEP.yaml [--profile P]` (what a run would do, without running it)."""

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
    table = sub.add_parser("table", help="aggregate a sweep's trials into results/<profile>/")
    table.add_argument("name", help="the sweep's name, e.g. table1")
    plan = sub.add_parser("plan", help="what `run` would do: trials, reward services, resources, "
                                        "whether the weights are here (runs nothing)")
    plan.add_argument("sweep", type=Path, help="a sweep file, e.g. sweeps/table3.yaml")
    for p in (run, table, plan):
        p.add_argument("--profile", default="local", help="local (default) or paper")
        p.add_argument("--results", type=Path, default=None,
                       help="results folder (default: the repository's results/)")
    try:
        args = parser.parse_args(argv)
        from study.run import DEFAULT_RESULTS

        results = args.results or DEFAULT_RESULTS
        if args.command == "run":
            from study.run import run_sweep

            run_sweep(args.sweep, args.profile, results)
        elif args.command == "table":
            from study.tables import write_table

            path = write_table(args.name, args.profile, results)
            print(path.read_text())
            print(f"wrote {path} and {path.with_suffix('.csv')}")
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
