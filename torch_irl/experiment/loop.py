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
from pathlib import Path
from typing import Any

import torch
import yaml

from torch_irl.config import ConfigError, ExperimentConfig, config_to_dict
from torch_irl.experiment.build import Setup, build
from torch_irl.experiment.evaluate import evaluate, log_images
from torch_irl.files import atomic_torch_save, atomic_write_text
from torch_irl.logger import RunLogger
from torch_irl.plots import save_png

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


def run(config: ExperimentConfig, run_dir: Path, *, resume: bool = False) -> dict[str, Any]:
    """Train and evaluate; write the run directory; return the final metrics.

    Raises:
        ConfigError: a config problem (nothing is written), or a run directory that exists
            without ``resume`` / lacks a checkpoint with it.
        TrainingDiverged: the loss became non-finite (the last checkpoint is kept).
    """
    resolved = config_to_dict(config)
    checkpoint_path = run_dir / "checkpoint.pt"
    state = None
    if resume:
        if not checkpoint_path.is_file():
            raise ConfigError(f"--resume {run_dir}: no checkpoint.pt there")
        state = torch.load(checkpoint_path, weights_only=False)
        if state.get("version") != CHECKPOINT_VERSION:
            raise ConfigError(
                f"{checkpoint_path}: unknown checkpoint version {state.get('version')}"
            )
    elif run_dir.exists() and any(run_dir.iterdir()):
        raise ConfigError(
            f"run directory {run_dir} exists and is not empty; use --resume {run_dir}"
        )
    setup = build(config)  # seeded: the same world, demonstrations and initial model
    if state is not None:
        setup.trainer.load_state_dict(state["trainer"])
    logger = RunLogger(
        run_dir / "tensorboard" if config.logging.tensorboard else None,
        total_steps=setup.trainer.total_steps,
        start_step=setup.trainer.step,
        progress=config.logging.progress,
    )
    setup.trainer.logger = logger
    try:
        if state is None:
            run_dir.mkdir(parents=True, exist_ok=True)
            atomic_write_text(run_dir / "config.yaml", yaml.safe_dump(resolved, sort_keys=False))
            setup.train_demos.save(run_dir / "demos_train.npz")
            if setup.validation_demos is not None:
                setup.validation_demos.save(run_dir / "demos_validation.npz")
            logger.text("config", _markdown_table(_flat(resolved)))
        return _train_and_evaluate(setup, logger, run_dir, resolved)
    finally:
        logger.close()


def _checkpoint(setup: Setup, run_dir: Path, resolved: dict[str, Any]) -> None:
    atomic_torch_save(
        run_dir / "checkpoint.pt",
        {"version": CHECKPOINT_VERSION, "config": resolved, "trainer": setup.trainer.state_dict()},
    )


def _train_and_evaluate(
    setup: Setup, logger: RunLogger, run_dir: Path, resolved: dict[str, Any]
) -> dict[str, Any]:
    log = setup.config.logging
    trainer = setup.trainer
    every = max(1, log.checkpoint_every)
    while not trainer.done:
        before = trainer.step
        trainer.fit(steps=every)
        _checkpoint(setup, run_dir, resolved)
        step = trainer.step
        if trainer.done:  # the final histograms and images follow below
            break
        if log.histogram_every and step // log.histogram_every > before // log.histogram_every:
            logger.histograms(trainer.named_parameters(), step)
        if log.image_every and step // log.image_every > before // log.image_every:
            log_images(setup, logger, trainer.fit(steps=0), step)
    result = trainer.fit(steps=0)
    evaluation = evaluate(setup, result)
    logger.scalars(trainer.step, evaluation.metrics)
    if evaluation.skipped:
        logger.text("eval/skipped", _markdown_table(evaluation.skipped, ("metric", "why")))
    if log.histogram_every:
        logger.histograms(trainer.named_parameters(), trainer.step)
    log_images(setup, logger, result, trainer.step)
    for name, image in trainer.figures().items():
        logger.image(f"images/{name}", image, trainer.step)
        save_png(run_dir / f"{name}.png", image)
    final = {k: v for k, v in result.metrics.items() if not k.startswith("time/")}
    hp_metrics = {k: v for k, v in {**final, **evaluation.metrics}.items() if math.isfinite(v)}
    logger.hparams(_flat(resolved), hp_metrics, trainer.step)
    if result.reward is not None:
        atomic_torch_save(run_dir / "reward.pt", result.reward.detach().cpu())
    atomic_torch_save(run_dir / "policy.pt", result.policy.detach().cpu())
    atomic_torch_save(
        run_dir / "parameters.pt",
        {name: t.detach().cpu() for name, t in trainer.named_parameters()},
    )
    summary = {
        "steps": trainer.step,
        "converged": bool(result.converged),
        **final,
        **evaluation.metrics,
        "skipped": evaluation.skipped,
    }
    atomic_write_text(
        run_dir / "metrics.json", json.dumps(summary, indent=2, sort_keys=True) + "\n"
    )
    return summary
