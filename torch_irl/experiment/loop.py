"""The run loop: the run directory, chunked training with checkpoints, resume, the outputs.

Files of a run directory (docs/quickstart.md): ``config.yaml``, ``demos_*.npz``,
``tensorboard/``, ``checkpoint.pt``, ``metrics.json``, ``policy.pt``, ``parameters.pt``,
``reward.pt`` (trainers that learn a reward) and one PNG per trainer figure; every file is
written atomically.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

from torch_irl.config import ExperimentConfig, config_to_dict
from torch_irl.data import Demonstrations
from torch_irl.experiment.build import Setup, build
from torch_irl.experiment.evaluate import evaluate, pictures
from torch_irl.experiment.rundir import (
    RunDirectoryError,
    RunLock,
    config_differences,
    create_unique,
    is_empty,
    load_checkpoint,
)
from torch_irl.files import atomic_torch_save, atomic_write_text
from torch_irl.logger import RunLogger
from torch_irl.plots import save_png
from torch_irl.trainers import TrainingDiverged
from torch_irl.trainers.protocol import Trainer

__all__ = ["CHECKPOINT_VERSION", "default_run_dir", "run"]

#: Version of checkpoint.pt.
CHECKPOINT_VERSION = 1


def default_run_dir(config: ExperimentConfig, root: Path = Path("runs")) -> Path:
    """``runs/<name>__seed<k>__<YYYYmmdd-HHMMSS>``."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return root / f"{config.name}__seed{config.seed}__{stamp}"


def _flat(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in data.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flat(v, key + "."))
        elif isinstance(v, bool | int | float | str):
            out[key] = v
        else:
            out[key] = str(v)
    return out


def _markdown_table(rows: dict[str, Any], header: tuple[str, str] = ("key", "value")) -> str:
    body = "\n".join(f"| `{k}` | `{v}` |" for k, v in rows.items())
    return f"| {header[0]} | {header[1]} |\n|---|---|\n" + body


def run(
    config: ExperimentConfig,
    run_dir: Path | None = None,
    *,
    resume: bool = False,
    announce: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Train and evaluate; write the run directory; return the final metrics.

    A fresh run builds every part first (config errors write nothing), then creates
    ``run_dir`` (default: a new unique ``runs/<name>__seed<k>__<time>``), locks it, and writes
    the config, the demonstrations and a step-0 checkpoint before the first step. A resume
    locks the directory, checks that ``config.yaml`` is the checkpoint's config, trains on the
    saved demonstrations from the checkpoint (from step 0 if the run died before its first
    one), and leaves a finished run untouched.

    Args:
        config: the run's config (for a resume, the one read from ``run_dir/config.yaml``).
        run_dir: where to write (required with ``resume``).
        resume: continue the run in ``run_dir``.
        announce: called with one-line messages for the user (the run directory, resume
            notes); None: silent.

    Raises:
        ConfigError: a config problem (nothing is written).
        RunDirectoryError: the directory is in use, not empty (without ``resume``),
            unreadable, or its config was edited since the checkpoint.
        TrainingDiverged: the run diverged (the last checkpoint is kept, and
            ``parameters.pt`` holds the parameters the trainer fell back to).
    """
    say = announce or (lambda message: None)
    resolved = config_to_dict(config)
    if resume:
        if run_dir is None:
            raise ValueError("resume needs the run directory")
        with RunLock(run_dir):
            return _resume(config, run_dir, resolved, say)
    setup = build(config)  # every config error surfaces here, before anything is written
    if run_dir is None:
        run_dir = create_unique(default_run_dir(config))
    else:
        if run_dir.exists() and not (run_dir.is_dir() and is_empty(run_dir)):
            raise _not_empty(run_dir)
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise RunDirectoryError(f"cannot create run directory {run_dir}: {err}") from None
    with RunLock(run_dir):
        if not is_empty(run_dir):  # another run got here first
            raise _not_empty(run_dir)
        say(f"run directory: {run_dir}")
        atomic_write_text(run_dir / "config.yaml", yaml.safe_dump(resolved, sort_keys=False))
        setup.train_demos.save(run_dir / "demos_train.npz")
        if setup.validation_demos is not None:
            setup.validation_demos.save(run_dir / "demos_validation.npz")
        _checkpoint(setup, run_dir, resolved)  # resumable from the very start
        return _logged(setup, run_dir, resolved, first=True)


def _not_empty(run_dir: Path) -> RunDirectoryError:
    return RunDirectoryError(
        f"run directory {run_dir} exists and is not empty; use --resume {run_dir}"
    )


def _resume(
    config: ExperimentConfig, run_dir: Path, resolved: dict[str, Any], say: Callable[[str], None]
) -> dict[str, Any]:
    checkpoint = run_dir / "checkpoint.pt"
    state = None
    if checkpoint.is_file():
        state = load_checkpoint(checkpoint, version=CHECKPOINT_VERSION)
        differences = config_differences(state["config"], resolved)
        if differences:
            raise RunDirectoryError(
                f"{run_dir / 'config.yaml'} differs from the checkpoint's config in "
                f"{'; '.join(differences)}; restore it, or start a new run"
            )
        if state.get("done") and (run_dir / "metrics.json").is_file():
            say(
                f"run directory {run_dir} is finished ({state['trainer']['step']} steps): unchanged"
            )
            summary: dict[str, Any] = json.loads((run_dir / "metrics.json").read_text())
            return summary
    demos = _saved_demos(run_dir)
    setup = build(config, demos=demos)  # seeded: the same world, expert and initial model
    if demos is None:  # the run died before writing them: write them now
        setup.train_demos.save(run_dir / "demos_train.npz")
        if setup.validation_demos is not None:
            setup.validation_demos.save(run_dir / "demos_validation.npz")
    if state is None:
        say(f"run directory {run_dir} has no checkpoint: starting at step 0 with its config.yaml")
        _checkpoint(setup, run_dir, resolved)
    else:
        setup.trainer.load_state_dict(state["trainer"])
        say(f"run directory {run_dir}: resuming at step {setup.trainer.step}")
    return _logged(setup, run_dir, resolved, first=state is None)


def _saved_demos(run_dir: Path) -> tuple[Demonstrations, Demonstrations | None] | None:
    """The demonstrations a run saved, or None if it died before saving them."""
    train = run_dir / "demos_train.npz"
    if not train.is_file():
        return None
    validation = run_dir / "demos_validation.npz"
    try:
        return (
            Demonstrations.load(train),
            Demonstrations.load(validation) if validation.is_file() else None,
        )
    except (FileNotFoundError, ValueError) as err:
        raise RunDirectoryError(f"cannot resume from {run_dir}: {err}") from None


def _logged(
    setup: Setup, run_dir: Path, resolved: dict[str, Any], *, first: bool
) -> dict[str, Any]:
    """Train and evaluate with the run's TensorBoard logger open."""
    config = setup.config
    logger = RunLogger(
        run_dir / "tensorboard" if config.logging.tensorboard else None,
        total_steps=setup.trainer.total_steps,
        start_step=setup.trainer.step,
        progress=config.logging.progress,
    )
    setup.trainer.logger = logger
    try:
        if first:
            logger.text("config", _markdown_table(_flat(resolved)))
        return _train_and_evaluate(setup, logger, run_dir, resolved)
    finally:
        logger.close()


def _save_parameters(trainer: Trainer, run_dir: Path) -> None:
    atomic_torch_save(
        run_dir / "parameters.pt",
        {name: t.detach().cpu() for name, t in trainer.named_parameters()},
    )


def _checkpoint(setup: Setup, run_dir: Path, resolved: dict[str, Any]) -> None:
    atomic_torch_save(
        run_dir / "checkpoint.pt",
        {
            "version": CHECKPOINT_VERSION,
            "config": resolved,
            "done": setup.trainer.done,
            "trainer": setup.trainer.state_dict(),
        },
    )


def _train_and_evaluate(
    setup: Setup, logger: RunLogger, run_dir: Path, resolved: dict[str, Any]
) -> dict[str, Any]:
    log = setup.config.logging
    trainer = setup.trainer
    chunk = max(1, log.checkpoint_every)
    while not trainer.done:
        before = trainer.step
        try:
            trainer.fit(steps=chunk)
        except TrainingDiverged:  # keep the parameters the trainer fell back to
            _save_parameters(trainer, run_dir)
            raise
        if trainer.step == before and not trainer.done:
            raise RuntimeError(
                f"{type(trainer).__name__}.fit(steps={chunk}) made no progress at step "
                f"{before}: a trainer must take a step or be done"
            )
        _checkpoint(setup, run_dir, resolved)
        step = trainer.step
        if trainer.done:  # the final histograms and images follow below
            break
        if log.histogram_every and step // log.histogram_every > before // log.histogram_every:
            logger.histograms(trainer.named_parameters(), step)
        if log.image_every and step // log.image_every > before // log.image_every:
            for name, image in pictures(setup, trainer.fit(steps=0)).items():
                logger.image(f"images/{name}", image, step)
        each = setup.config.evaluation.every
        if each and step // each > before // each:
            logger.scalars(step, evaluate(setup, trainer.fit(steps=0)).metrics)
    result = trainer.fit(steps=0)
    evaluation = evaluate(setup, result)
    logger.scalars(trainer.step, evaluation.metrics)
    final = {k: v for k, v in result.metrics.items() if not k.startswith("time/")}
    last = trainer.history[-1] if trainer.history else {}
    logger.scalars(trainer.step, {k: v for k, v in final.items() if k not in last})
    if evaluation.skipped:
        logger.text("eval/skipped", _markdown_table(evaluation.skipped, ("metric", "why")))
    if log.histogram_every:
        logger.histograms(trainer.named_parameters(), trainer.step)
    for name, image in {**pictures(setup, result), **trainer.figures()}.items():
        logger.image(f"images/{name}", image, trainer.step)
        save_png(run_dir / f"{name}.png", image)
    hp_metrics = {k: v for k, v in {**final, **evaluation.metrics}.items() if math.isfinite(v)}
    logger.hparams(_flat(resolved), hp_metrics, trainer.step)
    if result.reward is not None:
        atomic_torch_save(run_dir / "reward.pt", result.reward.detach().cpu())
    atomic_torch_save(run_dir / "policy.pt", result.policy.detach().cpu())
    _save_parameters(trainer, run_dir)
    summary = {
        "steps": trainer.step,
        "converged": bool(result.converged),
        "status": result.status,
        **final,
        **evaluation.metrics,
        "skipped": evaluation.skipped,
    }
    atomic_write_text(
        run_dir / "metrics.json", json.dumps(summary, indent=2, sort_keys=True) + "\n"
    )
    return summary
