"""The ``mpc-bridge`` command line."""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
from collections.abc import Sequence
from typing import Any

__all__ = ["main", "build_parser"]


def _parse_horizon(text: str) -> int | str:
    if text == "auto":
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--horizon expects a positive integer or 'auto', got {text!r}") from None


def _parse_override(text: str) -> tuple[str, Any]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"--set expects KEY=VALUE, got {text!r}")
    key, raw = text.split("=", 1)
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return key.strip(), value


def _study_list() -> str:
    from studies.runner import get_study, study_names

    lines = ["studies:"]
    for name in study_names():
        lines.append(f"  {name:<22} {get_study(name).description}")
    return "\n".join(lines)


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def _run_study_command(args: argparse.Namespace) -> int:
    from studies.runner import run_study

    if args.list:
        print(_study_list())
        return 0
    if args.name is None:
        raise ValueError("name the study to run (mpc-bridge study --list names them)")
    if args.out is None:
        raise ValueError("--out is required: the folder for the study's report and run store (e.g. --out runs)")
    if args.status:
        from studies.runner import format_status, study_status

        rows = study_status(args.name, out=args.out, quick=args.quick, seeds=args.seeds, first_seed=args.first_seed)
        print(format_status(args.name, rows))
        return 0
    return _run_grid("study", lambda: run_study(
        args.name, out=args.out, quick=args.quick, seeds=args.seeds, first_seed=args.first_seed, workers=args.workers,
        backend=args.backend, address=args.address, envs=args.envs, report_only=args.report_only,
        replace_unreproducible=args.replace_unreproducible))


def _run_grid(command: str, call: Any) -> int:
    """Run a study-like call: SIGTERM ends its workers as Ctrl-C does; failed runs give exit status 1."""
    from studies.runner import RunsFailed

    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        call()
    except RunsFailed as exc:
        print(f"mpc-bridge {command}: {exc}", file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGTERM, previous)
    return 0


def _run_compare_command(args: argparse.Namespace) -> int:
    import os

    from studies.compare import compare

    if os.getcwd() not in sys.path:  # --env my_plant:Id finds my_plant.py here, as `python -m` would (workers too)
        sys.path.insert(0, os.getcwd())
    return _run_grid("compare", lambda: compare(
        args.env, out=args.out, budgets=args.budgets, mismatch=args.mismatch, noise=args.noise, seeds=args.seeds,
        first_seed=args.first_seed, quick=args.quick, episodes=args.episodes, workers=args.workers,
        backend=args.backend, address=args.address))


def build_parser(*, list_studies: bool = True) -> argparse.ArgumentParser:
    """The argument parser of ``mpc-bridge`` (sub-commands ``train``, ``study``, ``compare``, ``demo``).

    Parameters
    ----------
    list_studies : bool, default True
        Name the registered studies in ``study --help`` (imports the study catalog).

    Returns
    -------
    argparse.ArgumentParser
        The parser.
    """
    from learned_mpc.run import ALGOS

    parser = argparse.ArgumentParser(prog="mpc-bridge", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    tr = sub.add_parser("train", help="train one agent and write eval.csv, episodes.csv, config.json")
    tr.add_argument("--env", required=True, help="gymnasium id, e.g. CartPole-v1")
    tr.add_argument("--algo", required=True, choices=ALGOS)
    tr.add_argument("--horizon", type=_parse_horizon, default=None,
                    help="model horizon N (or n of n-step TD); 'auto' (dqn-mpc, ddpg-mpc): N chosen during training")
    tr.add_argument("--model", choices=("separate", "joint"), default="separate")
    tr.add_argument("--buffer-size", type=int, default=None)
    budget = tr.add_mutually_exclusive_group()
    budget.add_argument("--steps", type=int, default=None, help="budget in env steps")
    budget.add_argument("--episodes", type=int, default=None, help="budget in episodes")
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--preset", choices=("paper", "tuned"), default="tuned")
    tr.add_argument("--quick", action="store_true", help="small budget and networks (minutes)")
    tr.add_argument("--eval-every", type=int, default=None)
    tr.add_argument("--eval-episodes", type=int, default=None)
    tr.add_argument("--set", dest="overrides", action="append", type=_parse_override, default=[],
                    metavar="KEY=VALUE", help="override a config field (repeatable; VALUE is JSON or text)")
    tr.add_argument("--no-progress", action="store_true")
    tr.add_argument("--no-resume", action="store_true", help="start afresh even if a checkpoint exists")
    tr.add_argument("--force-bf16", action="store_true", help="run precision=bf16-mixed on a CPU without native bf16")
    tr.add_argument("--safety-filter", action="store_true",
                    help="filter every action (training and evaluation) with the SafetyFilter of the env's plant "
                         "declaration; the agent learns from the applied action; episodes.csv gains violations and "
                         "interventions (dqn, dqn-mpc, ddpg, ddpg-mpc)")
    tr.add_argument("--out", required=True, help="run folder")

    st = sub.add_parser("study", help="run a study (grid of runs) and write results.csv, summary.md, PNGs",
                        description="Run (or resume) a registered study: its runs live in the run store OUT/runs "
                                    "(keyed by identity, shared between studies), its report in OUT/NAME "
                                    "(OUT/NAME-quick with --quick).",
                        epilog=_study_list() if list_studies else None,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    st.add_argument("name", nargs="?", help="the study (see --list)")
    st.add_argument("--list", action="store_true", help="name every study with its one-line description")
    st.add_argument("--status", action="store_true",
                    help="print the state of each run in the store (Markdown) and exit; starts and writes nothing")
    st.add_argument("--quick", action="store_true", help="the study's quick preset (minutes)")
    st.add_argument("--seeds", type=int, default=None, help="number of seeds (default: the preset's)")
    st.add_argument("--first-seed", type=int, default=None,
                    help="first seed (default 100; below 100 the report is marked as development, not results)")
    st.add_argument("--workers", type=int, default=None, help="runs at a time (default: the number of CPUs)")
    st.add_argument("--backend", choices=("local", "ray"), default="local")
    st.add_argument("--address", default=None, help="Ray cluster address (with --backend ray)")
    st.add_argument("--envs", nargs="+", default=None, metavar="ENV",
                    help="run only the runs on these envs (the report covers the whole grid, the rest as unfinished)")
    st.add_argument("--force-bf16", action="store_true", help="run bf16-mixed runs on a CPU without native bf16")
    st.add_argument("--report-only", action="store_true",
                    help="run nothing: write the report from the runs done in the store (the rest as unfinished)")
    st.add_argument("--replace-unreproducible", action="store_true",
                    help="a done run whose missing weights do not recompute bit for bit here (another machine or "
                         "library) is replaced by its recomputation, instead of failing the runs that need it")
    st.add_argument("--out", default=None, help="output root: OUT/NAME for the report, OUT/runs for the runs")

    co = sub.add_parser("compare", help="classical MPC against MPC-RL on one plant (yours too): the "
                                        "classical-vs-learned grid, report in OUT/compare-<env>",
                        description="Run (or resume) the classical-vs-learned grid on one env with a plant "
                                    "declaration (README 'Your own plant'): true-model, identified and learned "
                                    "controllers at equal samples, nominal and under each --mismatch / --noise.")
    co.add_argument("--env", required=True, help="env id with a plant declaration; module:Id imports module first")
    co.add_argument("--budgets", type=int, nargs="+", default=None, metavar="S",
                    help="sample budgets (default 1000 5000 20000; --quick 300 600)")
    co.add_argument("--mismatch", nargs="+", action="extend", default=[], metavar="NAME=FACTOR",
                    help="a setting scaling a declared parameter (repeatable)")
    co.add_argument("--noise", type=float, nargs="+", action="extend", default=[], metavar="SIGMA",
                    help="a setting with process noise of this std on the declared states (repeatable)")
    co.add_argument("--seeds", type=int, default=None, help="number of seeds (default 3; --quick 1)")
    co.add_argument("--first-seed", type=int, default=None, help="first seed (default 100)")
    co.add_argument("--episodes", type=int, default=None, help="evaluation episodes per run (default 10; --quick 2)")
    co.add_argument("--quick", action="store_true", help="tiny budgets and quick networks (minutes)")
    co.add_argument("--workers", type=int, default=None, help="runs at a time (default: the number of CPUs)")
    co.add_argument("--backend", choices=("local", "ray"), default="local")
    co.add_argument("--address", default=None, help="Ray cluster address (with --backend ray)")
    co.add_argument("--out", required=True, help="output root: OUT/compare-<env> for the report, OUT/runs for runs")

    de = sub.add_parser("demo", help="the README's main job: classical MPC next to MPC-RL, on local files")
    de.add_argument("--out", default="runs/demo")
    de.add_argument("--seed", type=int, default=0)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``mpc-bridge`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser(list_studies="study" in argv).parse_args(argv)
    if getattr(args, "force_bf16", False):  # an environment variable: study workers and Ray tasks see it too
        from learned_mpc.options import FORCE_BF16_ENV

        os.environ[FORCE_BF16_ENV] = "1"
    try:
        if args.command == "train":
            from learned_mpc.run import TrainOptions, train

            options = TrainOptions(
                env_id=args.env, algo=args.algo, out=args.out, horizon=args.horizon, model=args.model,
                buffer_size=args.buffer_size, steps=args.steps, episodes=args.episodes, seed=args.seed,
                preset=args.preset, quick=args.quick, eval_every=args.eval_every,
                eval_episodes=args.eval_episodes, overrides=dict(args.overrides),
                progress=not args.no_progress, resume=not args.no_resume,
            )
            if args.safety_filter:
                from studies.safety import train_with_safety_filter

                summary = train_with_safety_filter(options)
            else:
                summary = train(options)
            print(json.dumps(summary, indent=2, sort_keys=True, default=str))
        elif args.command == "study":
            return _run_study_command(args)
        elif args.command == "compare":
            return _run_compare_command(args)
        elif args.command == "demo":
            from studies.demo import run_demo

            run_demo(out=args.out, seed=args.seed)
    except (ValueError, TypeError) as exc:
        print(f"mpc-bridge {args.command}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"mpc-bridge {args.command}: interrupted; finished runs are kept, rerun the same command to resume",
              file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader of stdout left (``| head``): no traceback, and none at exit either
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
