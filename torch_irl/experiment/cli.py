"""The command line: ``python train.py CONFIG`` and the ``torch-irl`` console script."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from torch_irl.config import ConfigError, load_config, parse_config, read_yaml
from torch_irl.experiment.loop import RunInterrupted, run
from torch_irl.experiment.rundir import RunDirectoryError, refuse_links
from torch_irl.trainers import TrainingDiverged

__all__ = ["main", "parser", "sweep_main", "sweep_parser", "train_main"]


def parser() -> argparse.ArgumentParser:
    """The argument parser of ``torch-irl train`` / ``train.py``."""
    p = argparse.ArgumentParser(
        prog="torch-irl train",
        description="Train an IRL model from a YAML config and write a run directory.",
    )
    p.add_argument("config", nargs="?", help="the YAML config (omit with --resume)")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config key, e.g. --set trainer.lr=0.1 (repeatable)",
    )
    p.add_argument("--run-dir", type=Path, help="where to write the run (default runs/...)")
    p.add_argument(
        "--resume",
        type=Path,
        metavar="DIR",
        help="continue the run in DIR from its last checkpoint",
    )
    return p


def _resumable(run_dir: Path, command: str) -> Path:
    """``run_dir/config.yaml``, checked before it is read.

    Raises:
        RunDirectoryError: ``run_dir`` is not a directory, holds links where a run writes,
            or has no ``config.yaml`` (the run stopped before writing it: start it again).
    """
    if not run_dir.is_dir():
        raise RunDirectoryError(f"cannot resume {run_dir}: no such run directory")
    refuse_links(run_dir)
    path = run_dir / "config.yaml"
    if not path.is_file():
        raise RunDirectoryError(
            f"cannot resume {run_dir}: no such config file {path} (the run stopped before "
            f"writing it, or this is not a run directory); start the run again with: "
            f"{command} CONFIG --run-dir {run_dir}"
        )
    return path


def _interrupted(err: RunInterrupted, command: str) -> str:
    """The one line for Ctrl-C: where the run stopped and how to continue it."""
    if not err.started:
        return (
            f"interrupted before {err.run_dir / 'config.yaml'} was written; start the run "
            f"again with: {command} CONFIG --run-dir {err.run_dir}"
        )
    at = "" if err.step is None else f" at step {err.step}"
    since = (
        f" (it continues from the checkpoint of step {err.checkpoint_step})"
        if err.checkpoint_step is not None and err.checkpoint_step != err.step
        else ""
    )
    return f"interrupted{at}; resume with: {command} --resume {err.run_dir}{since}"


def train_main(argv: Sequence[str] | None = None, *, command: str = "python train.py") -> int:
    """``train.py`` / ``torch-irl train``: returns the exit status (2 for a config error, 1
    for a failed run, 130 for Ctrl-C).

    Args:
        argv: the arguments (default ``sys.argv[1:]``).
        command: how the user runs this, for the messages that say what to type next.
    """
    args = parser().parse_args(argv)
    try:
        if args.resume is not None:
            if args.config is not None or args.overrides or args.run_dir is not None:
                raise ConfigError(
                    "--resume DIR takes its config from DIR/config.yaml; give no "
                    "config, --set or --run-dir with it"
                )
            path = _resumable(args.resume, command)
            config = parse_config(read_yaml(path), source=str(path))
            run_dir = args.resume
        else:
            if args.config is None:
                raise ConfigError("give a config file (or --resume DIR)")
            config = load_config(args.config, args.overrides)
            run_dir = args.run_dir
        summary = run(config, run_dir, resume=args.resume is not None, announce=print)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except TrainingDiverged as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    except OSError as err:  # a full disk, a directory made read-only mid-run, ...
        where = f"{err.filename}: " if err.filename else ""
        print(f"error: {where}{err.strerror or err}", file=sys.stderr)
        return 1
    except RunInterrupted as err:  # Ctrl-C: the last checkpoint is intact
        print(_interrupted(err, command), file=sys.stderr)
        return 130
    except KeyboardInterrupt:  # before the run directory was locked (it is empty, if made)
        print("interrupted", file=sys.stderr)
        return 130
    for key in sorted(k for k in summary if k.startswith("eval/")):
        print(f"  {key:32s} {summary[key]:.6g}")
    for key, why in summary["skipped"].items():
        print(f"  {key:32s} skipped: {why}")
    if "estimate_table" in summary:
        print(summary["estimate_table"])
    for warning in summary.get("warnings", []):
        print(f"  warning: {warning}")
    print(f"  stopped: {summary.get('status') or summary['steps']}")
    return 0


def sweep_parser() -> argparse.ArgumentParser:
    """The argument parser of ``torch-irl sweep``."""
    p = argparse.ArgumentParser(
        prog="torch-irl sweep",
        description="Run every trial of a sweep file (seeds × a grid of overrides) on Ray, "
        "then write sweep.json, sweep.csv, summary.csv and sweep.png in its directory.",
    )
    p.add_argument("sweep", nargs="?", help="the sweep YAML file (omit with --summarise)")
    p.add_argument("--root", type=Path, default=Path("runs"), help="runs root (default runs)")
    p.add_argument(
        "--address",
        help="an existing Ray cluster: auto, HOST:PORT or ray://HOST:PORT (default: start "
        "Ray on this machine)",
    )
    p.add_argument("--cpus", type=int, help="CPUs of a local Ray (default: all)")
    p.add_argument("--threads", type=int, default=1, help="threads per trial (default 1)")
    p.add_argument(
        "--summarise", type=Path, metavar="DIR", help="rebuild DIR's table and figure only"
    )
    return p


def sweep_main(argv: Sequence[str] | None = None) -> int:
    """``torch-irl sweep``: 0 when every trial succeeded, 1 when one failed, 2 for a bad
    sweep file or Ray that cannot start."""
    from torch_irl.sweep import SweepError, load_sweep, run_sweep, summarise

    args = sweep_parser().parse_args(argv)
    try:
        if args.summarise is not None:
            if args.sweep is not None:
                raise SweepError("--summarise DIR reads DIR's sweep; give no sweep file with it")
            table = summarise(args.summarise, announce=print)
            failed = sum(r["status"] == "failed" for r in table["trials"])
        else:
            if args.sweep is None:
                raise SweepError("give a sweep file (or --summarise DIR)")
            if args.threads < 1 or (args.cpus is not None and args.cpus < 1):
                raise SweepError("--threads and --cpus must be >= 1")
            table = run_sweep(
                load_sweep(args.sweep),
                root=args.root,
                address=args.address,
                n_cpus=args.cpus,
                threads=args.threads,
                announce=print,
            )
            failed = table["failed"]
    except SweepError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # a full disk, a directory made read-only mid-sweep, ...
        where = f"{err.filename}: " if err.filename else ""
        print(f"error: {where}{err.strerror or err}", file=sys.stderr)
        return 1
    statuses = [r["status"] for r in table["trials"]]
    print(f"{statuses.count('done')} of {len(statuses)} trials done, {failed} failed")
    return 1 if failed or statuses.count("done") < len(statuses) else 0


def _train_command(argv: Sequence[str]) -> int:
    return train_main(argv, command="torch-irl train")


#: The console script's subcommands: name → (one-line summary, entry point).
COMMANDS = {
    "train": ("train from a YAML config and write a run directory", _train_command),
    "sweep": ("run a sweep over seeds and hyper-parameters on Ray", sweep_main),
}


def _usage() -> str:
    lines = ["usage: torch-irl COMMAND [ARGS ...]", "", "commands:"]
    lines += [f"  {name:8s}{summary}" for name, (summary, _) in COMMANDS.items()]
    lines += ["", "torch-irl COMMAND --help describes a command, e.g. torch-irl train --help"]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``torch-irl``: the console script; ``torch-irl --help`` lists the commands."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    if argv[0] not in COMMANDS:
        known = ", ".join(COMMANDS)
        print(f"error: unknown command {argv[0]!r}; the commands are: {known}", file=sys.stderr)
        return 2
    return COMMANDS[argv[0]][1](argv[1:])
