"""Command line: `python -m ftlkit train|transfer ...` (see README.md)."""
from __future__ import annotations

import argparse
import sys

from ftlkit.config import parse_set


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, default=None, help="run seed (default: the profile's)")
    p.add_argument("--out", required=True, help="run folder; rerunning on it resumes")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ftlkit", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("train", help="a source (several tasks) or from-scratch (one task) run")
    p.add_argument("--params", default="smoke", help="profile name in params/ or a YAML path")
    p.add_argument("--tasks", default=None, help="comma-separated short task names")
    _common(p)
    p = sub.add_parser("transfer", help="a target run initialised from a finished source run")
    p.add_argument("--source", required=True, help="the source run folder")
    p.add_argument("--target", required=True, help="target task short name")
    p.add_argument("--omega", type=float, default=0.2, help="fraction omega in [0, 1]")
    p.add_argument("--plan", default="paper", help="paper | dynamics | full | scratch")
    p.add_argument("--params", default=None, help="profile or YAML (default: the source run's params)")
    _common(p)
    args = parser.parse_args(argv)

    from ftlkit import experiment  # after parsing: --help stays fast
    try:
        overrides = parse_set(args.set)
        if args.command == "train":
            experiment.train_run(args.out, args.params, args.tasks, args.seed, overrides, not args.no_progress)
        else:
            experiment.transfer_run(args.out, args.source, args.target, args.omega, args.plan, args.params,
                                    args.seed, overrides, not args.no_progress)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
