"""The run loop: the run directory, chunked training with checkpoints, resume, the outputs.

Files of a run directory (docs/quickstart.md): ``config.yaml``, ``demos_*.npz``,
``tensorboard/``, ``checkpoint.pt``, ``metrics.json``, ``trap_states.json`` (worlds with
terminal states), ``policy.pt``, ``parameters.pt``, ``reward.pt`` (trainers that learn a
reward) and one PNG per trainer figure; every file is written atomically.

A run writes, in this order: the directory, its lock, ``config.yaml``, ``demos_train.npz``,
``demos_validation.npz``, the step-0 ``checkpoint.pt`` (which records the run's inputs:
digests of its demonstrations and of the world it built), a checkpoint every
``logging.checkpoint_every`` steps, the outputs, and ``metrics.json`` last. A run killed
between any two of these resumes to the uninterrupted run's results, or is refused with one
line saying what to do: before ``config.yaml`` there is nothing to resume (the directory
takes a new run); before the step-0 checkpoint the inputs are not yet recorded, so they are
rebuilt from ``config.yaml`` and any saved demonstrations must equal them; after it, the
saved files must match the recorded digests.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import yaml

import torch_irl.experiment.layout as layout
from torch_irl.config import ExperimentConfig, config_to_dict, parse_config, read_yaml
from torch_irl.experiment.build import Setup, build
from torch_irl.experiment.estimation import estimation
from torch_irl.experiment.evaluate import evaluate, pictures
from torch_irl.experiment.rundir import (
    RunDirectoryError,
    RunLock,
    check_demos,
    config_differences,
    create_unique,
    demos_digest,
    digest,
    dotted,
    is_empty,
    load_checkpoint,
    refuse_links,
)
from torch_irl.files import atomic_torch_save, atomic_write_text, remove_temporaries
from torch_irl.logger import RunLogger
from torch_irl.plots import save_png
from torch_irl.trainers import TrainingDiverged
from torch_irl.trainers.protocol import Trainer

__all__ = ["CHECKPOINT_VERSION", "RunInterrupted", "default_run_dir", "run"]

#: Version of checkpoint.pt (2: the checkpoint records the digests of the run's inputs; 3: a
#: trainer's state is its declared attributes, ``torch_irl.trainers.loop.TrainingLoop``).
CHECKPOINT_VERSION = 3

#: What a checkpoint of an older version needs, for the error that refuses it.
_UPGRADE = (
    "version 3 stores a trainer's state as its declared attributes, version 2 added the "
    "digests of the run's demonstrations and world that a resume checks; finish the run "
    "with the torch_irl that wrote it, or start it again"
)


class RunInterrupted(KeyboardInterrupt):
    """A run stopped by Ctrl-C (SIGINT); its last checkpoint is intact.

    A ``KeyboardInterrupt``, so that code catching ``Exception`` lets it through.

    Attributes:
        run_dir: the run directory.
        step: the trainer's step when interrupted (None: before the trainer was built).
        checkpoint_step: the step of the last checkpoint, where a resume continues (None:
            none was written or read yet).
        started: whether ``config.yaml`` was written; if not, nothing is left to resume and
            the directory takes a new run.
    """

    def __init__(
        self, run_dir: Path, *, step: int | None, checkpoint_step: int | None, started: bool
    ) -> None:
        super().__init__(f"interrupted: {run_dir}")
        self.run_dir = run_dir
        self.step = step
        self.checkpoint_step = checkpoint_step
        self.started = started


def default_run_dir(config: ExperimentConfig, root: Path = Path("runs")) -> Path:
    """``runs/<name>__seed<k>__<YYYYmmdd-HHMMSS>``."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return root / f"{config.name}__seed{config.seed}__{stamp}"


def _hparams(resolved: dict[str, Any]) -> dict[str, Any]:
    """A resolved config by key path, as TensorBoard shows it (the config table, the
    hparams): every value that is not a scalar or a string written as its ``str``."""
    return {
        k: v if isinstance(v, bool | int | float | str) else str(v)
        for k, v in dotted(resolved).items()
    }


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
    the config, the demonstrations and a step-0 checkpoint recording them before the first
    step. A resume locks the directory, refuses links among the files a run writes, removes
    the temporary files of killed writes, checks that ``config.yaml`` is the checkpoint's
    config and that the saved demonstrations and the world are the ones it records, and
    trains from the checkpoint (from step 0 if the run died before its first one); a
    finished run is left untouched (its ``metrics.json`` is written again if unreadable).

    Args:
        config: the run's config (for a resume, the one read from ``run_dir/config.yaml``).
        run_dir: where to write (required with ``resume``).
        resume: continue the run in ``run_dir``.
        announce: called with one-line messages for the user (the run directory, resume
            notes); None: silent.

    Raises:
        ConfigError: a config problem (nothing is written).
        RunDirectoryError: the directory is in use, not empty (without ``resume``), holds a
            link where a run writes, is unreadable, or its config, demonstrations, world or
            checkpoint do not belong to this run.
        TrainingDiverged: the run diverged (the last checkpoint is kept, and
            ``parameters.pt`` holds the parameters the trainer fell back to).
        RunInterrupted: Ctrl-C, once the run directory is locked (the last checkpoint is
            kept).
    """
    say = announce or (lambda message: None)
    resolved = config_to_dict(config)
    if resume:
        if run_dir is None:
            raise ValueError("resume needs the run directory")
        with RunLock(run_dir), _interruptible(run_dir) as progress:
            return _resume(config, run_dir, resolved, say, progress)
    setup = build(config)  # every config error surfaces here, before anything is written
    if run_dir is None:
        run_dir = create_unique(default_run_dir(config))
    else:
        if run_dir.exists() and not run_dir.is_dir():
            raise RunDirectoryError(
                f"run directory {run_dir} is a file, not a directory; give another --run-dir"
            )
        if run_dir.exists() and not is_empty(run_dir):
            raise _not_empty(run_dir)
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise RunDirectoryError(f"cannot create run directory {run_dir}: {err}") from None
    with RunLock(run_dir), _interruptible(run_dir) as progress:
        if not is_empty(run_dir):  # another run got here first
            raise _not_empty(run_dir)
        remove_temporaries(run_dir)  # of a run killed before it wrote config.yaml
        say(f"run directory: {run_dir}")
        current = progress.start(_Run(setup, run_dir, resolved, _inputs(setup)))
        current.write_inputs()  # resumable from the very start
        return _logged(current, first=True)


def _not_empty(run_dir: Path) -> RunDirectoryError:
    return RunDirectoryError(
        f"run directory {run_dir} exists and is not empty; use --resume {run_dir}"
    )


@dataclass
class _Run:
    """A run in progress: its parts, its directory, its config and the digests of its inputs
    (what every checkpoint records)."""

    setup: Setup
    run_dir: Path
    resolved: dict[str, Any]
    inputs: dict[str, str | None]

    def write_inputs(self) -> None:
        """``config.yaml``, the demonstrations, and the step-0 checkpoint that records them."""
        setup = self.setup
        atomic_write_text(
            self.run_dir / layout.CONFIG, yaml.safe_dump(self.resolved, sort_keys=False)
        )
        setup.train_demos.save(self.run_dir / layout.DEMOS[0])
        if setup.validation_demos is not None:
            setup.validation_demos.save(self.run_dir / layout.DEMOS[1])
        data = setup.config.data
        if setup.panel is not None and data.path is None:  # the simulated data, to read back
            state = data.state if isinstance(data.state, str) else "state"
            setup.panel.to_csv(
                self.run_dir / layout.PANEL,
                unit=data.unit,
                time=data.time,
                state=state,
                action=data.action,
            )
        self.checkpoint()

    def checkpoint(self) -> None:
        trainer = self.setup.trainer
        atomic_torch_save(
            self.run_dir / layout.CHECKPOINT,
            {
                "version": CHECKPOINT_VERSION,
                "config": self.resolved,
                "inputs": self.inputs,
                "done": trainer.done,
                "trainer": trainer.state_dict(),
            },
        )


class _Progress:
    """Where a run stands, for the message of an interrupted one."""

    run: _Run | None = None

    def start(self, run: _Run) -> _Run:
        self.run = run
        return run


@contextlib.contextmanager
def _interruptible(run_dir: Path) -> Iterator[_Progress]:
    """Turn Ctrl-C inside the block into :class:`RunInterrupted` (where to resume from)."""
    progress = _Progress()
    try:
        yield progress
    except KeyboardInterrupt:
        current = progress.run
        raise RunInterrupted(
            run_dir,
            step=None if current is None else current.setup.trainer.step,
            checkpoint_step=_saved_step(run_dir),
            started=(run_dir / layout.CONFIG).is_file(),
        ) from None


def _saved_step(run_dir: Path) -> int | None:
    """The step of ``run_dir``'s checkpoint (read back: it is what a resume continues from),
    or None where there is none that this torch_irl reads."""
    try:
        state = load_checkpoint(run_dir / layout.CHECKPOINT, version=CHECKPOINT_VERSION)
        return int(state["trainer"]["step"])
    except (RunDirectoryError, KeyError, TypeError, ValueError):
        return None


def _inputs(setup: Setup) -> dict[str, str | None]:
    """Digests of what a run learns from: the world (its MDP, true reward, features and
    expert policy) and the demonstrations (None: no validation file)."""
    mdp = setup.world.mdp
    horizon = -1 if mdp.horizon is None else mdp.horizon
    world = digest(
        mdp.next_state,
        mdp.prob,
        mdp.initial,
        mdp.terminal,
        mdp.allowed,
        torch.tensor([mdp.discount], dtype=torch.float64),
        torch.tensor([horizon]),
        setup.world.true_reward,
        setup.features,
        setup.expert_policy,
    )
    validation = setup.validation_demos
    inputs = {
        "world": world,
        layout.DEMOS[0]: demos_digest(setup.train_demos),
        layout.DEMOS[1]: None if validation is None else demos_digest(validation),
    }
    if setup.panel is not None:  # every row, where the demonstrations drop each last action
        p = setup.panel
        inputs["panel"] = digest(p.unit, p.time, p.state, p.action)
    return inputs


def _resume(
    config: ExperimentConfig,
    run_dir: Path,
    resolved: dict[str, Any],
    say: Callable[[str], None],
    progress: _Progress,
) -> dict[str, Any]:
    refuse_links(run_dir)
    remove_temporaries(run_dir)  # we hold the lock: no write is under way
    checkpoint = run_dir / layout.CHECKPOINT
    if not checkpoint.is_file():
        current = progress.start(_rebuilt(config, run_dir, resolved))
        say(
            f"run directory {run_dir} has no checkpoint: starting at step 0 with its "
            f"{layout.CONFIG}"
        )
        current.write_inputs()
        return _logged(current, first=True)
    state = load_checkpoint(checkpoint, version=CHECKPOINT_VERSION, upgrade=_UPGRADE)
    _same_config(state["config"], resolved, run_dir, "the checkpoint's config")
    if state.get("done"):
        summary = _finished_summary(run_dir, state)
        if summary is not None:
            say(f"run directory {run_dir} is finished ({summary['steps']} steps): unchanged")
            return summary
    inputs = _recorded_inputs(state, checkpoint)
    saved = check_demos(run_dir, inputs, source="the checkpoint", required=True)
    # seeded: the same world, expert and initial model, trained on the saved demonstrations
    setup = build(config, demos=(saved[layout.DEMOS[0]], saved.get(layout.DEMOS[1])))
    if _inputs(setup).get("panel") != inputs.get("panel"):
        raise RunDirectoryError(
            f"{run_dir / layout.CONFIG} reads a panel (data.path "
            f"{config.data.path or '(simulated)'}) that differs from the one the checkpoint "
            "records; restore it, or start a new run"
        )
    if _inputs(setup)["world"] != inputs["world"]:
        what = f"world.path {config.world.params['path']}" if config.world.kind == "file" else ""
        raise RunDirectoryError(
            f"{run_dir / layout.CONFIG} builds a world that differs from the one the "
            f"checkpoint records ({what or 'a world file'}, the Gymnasium environment or "
            "torch_irl changed since the run started); restore it, or start a new run"
        )
    current = progress.start(_Run(setup, run_dir, resolved, inputs))
    _restore(setup.trainer, state, checkpoint)
    say(f"run directory {run_dir}: resuming at step {setup.trainer.step}")
    return _logged(current, first=False)


def _same_config(
    saved: Mapping[str, Any], resolved: dict[str, Any], run_dir: Path, what: str
) -> None:
    differences = config_differences(saved, resolved)
    if differences:
        raise RunDirectoryError(
            f"{run_dir / layout.CONFIG} differs from {what} in {'; '.join(differences)}; "
            "restore it, or start a new run"
        )


def _rebuilt(config: ExperimentConfig, run_dir: Path, resolved: dict[str, Any]) -> _Run:
    """A run that died before its step-0 checkpoint: nothing it wrote was recorded, so its
    inputs are rebuilt from the config; a demonstration file it saved must equal them (it
    may not, if ``expert.demos_file`` changed since)."""
    path = run_dir / layout.CONFIG
    if path.is_file():  # (a caller of run() passes the config; train.py read it from here)
        saved = config_to_dict(parse_config(read_yaml(path), source=str(path)))
        _same_config(saved, resolved, run_dir, "the config to resume with")
    setup = build(config)
    inputs = _inputs(setup)
    check_demos(run_dir, inputs, source=layout.CONFIG, required=False)
    return _Run(setup, run_dir, resolved, inputs)


def _recorded_inputs(state: Mapping[str, Any], path: Path) -> dict[str, str | None]:
    inputs = state.get("inputs")
    names = ("world", *layout.DEMOS)
    if (
        not isinstance(inputs, dict)
        or not set(names) <= inputs.keys() <= {*names, "panel"}
        or not all(isinstance(inputs[k], str) for k in names[:2])
        or not isinstance(inputs[layout.DEMOS[1]], str | None)
        or not isinstance(inputs.get("panel"), str | None)
    ):
        raise RunDirectoryError(f"{path}: not a torch_irl checkpoint (no record of its inputs)")
    return dict(inputs)


def _finished_summary(run_dir: Path, state: Mapping[str, Any]) -> dict[str, Any] | None:
    """A finished run's ``metrics.json``, or None where it is missing or is not this run's
    (unreadable, or of another step): the run is then evaluated again, which reproduces it
    (evaluation is seeded)."""
    try:
        summary = json.loads((run_dir / layout.METRICS).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    step = state["trainer"].get("step") if isinstance(state["trainer"], dict) else None
    if isinstance(summary, dict) and summary.get("steps") == step:
        return summary
    return None


def _mismatch(template: Any, value: Any, where: str) -> str | None:
    """How a checkpoint's trainer state departs from a fresh trainer's ``state_dict()``, or
    None: the same keys in every mapping of named entries, a tensor wherever the fresh one
    has a tensor, of its dtype, dimensions and sizes (but the first, along which records of
    steps and episodes grow)."""
    if isinstance(template, Mapping) and template and all(isinstance(k, str) for k in template):
        if not isinstance(value, Mapping):
            return f"{where} is a {type(value).__name__}, not a mapping"
        missing = [k for k in template if k not in value]
        if missing:
            return f"{where}.{missing[0]} is missing"
        extra = [str(k) for k in value if k not in template]
        if extra:
            return f"{where}.{extra[0]} is not part of this trainer's state"
        for key in template:
            problem = _mismatch(template[key], value[key], f"{where}.{key}")
            if problem:
                return problem
    elif isinstance(template, torch.Tensor):
        if not isinstance(value, torch.Tensor):
            return f"{where} is a {type(value).__name__}, not a tensor"
        if (value.dtype, value.shape[1:]) != (template.dtype, template.shape[1:]) or (
            value.ndim != template.ndim
        ):
            return (
                f"{where} is a {value.dtype} tensor of shape {tuple(value.shape)}, where "
                f"this run has {template.dtype} of shape {tuple(template.shape)}"
            )
    return None


def _restore(trainer: Trainer, state: Mapping[str, Any], path: Path) -> None:
    """Load a checkpoint's trainer state, checked against this run's trainer.

    Raises:
        RunDirectoryError: a key missing or foreign, a tensor of the wrong dtype or shape,
            anything ``load_state_dict`` refuses, or a step that is not a point of this run
            (outside [0, total_steps], or not matching the history or ``done``).
    """
    problem = _mismatch(trainer.state_dict(), state["trainer"], "trainer")
    if problem:
        raise RunDirectoryError(f"{path}: {problem}; it is not a checkpoint of this run")
    try:
        trainer.load_state_dict(state["trainer"])
    except Exception as err:  # whatever a trainer's loading raises on a state not its own
        message = " ".join(str(err).split()) or type(err).__name__
        raise RunDirectoryError(
            f"{path}: its trainer state does not fit this run ({message})"
        ) from None
    step, total, entries = trainer.step, trainer.total_steps, len(trainer.history)
    if not (0 <= step <= total and step <= entries <= step + 1) or trainer.done != bool(
        state.get("done")
    ):
        raise RunDirectoryError(
            f"{path}: step {step} (with {entries} history entries, done={state.get('done')}) "
            f"is not a point of this run of {total} steps; it is not a checkpoint of this run"
        )


def _logged(current: _Run, *, first: bool) -> dict[str, Any]:
    """Train and evaluate with the run's TensorBoard logger open."""
    setup = current.setup
    config = setup.config
    logger = RunLogger(
        current.run_dir / layout.TENSORBOARD if config.logging.tensorboard else None,
        total_steps=setup.trainer.total_steps,
        start_step=setup.trainer.step,
        progress=config.logging.progress,
    )
    setup.trainer.logger = logger
    try:
        if first:
            logger.text("config", _markdown_table(_hparams(current.resolved)))
        summary = _train_and_evaluate(current, logger)
    except BaseException:
        with contextlib.suppress(Exception):  # the error under way is the one to report
            logger.close()
        raise
    logger.close()  # (a failed write of the events surfaces here at the latest)
    return summary


def _save_parameters(trainer: Trainer, run_dir: Path) -> None:
    atomic_torch_save(
        run_dir / layout.PARAMETERS,
        {name: t.detach().cpu() for name, t in trainer.named_parameters()},
    )


def _train_and_evaluate(current: _Run, logger: RunLogger) -> dict[str, Any]:
    setup, run_dir, resolved = current.setup, current.run_dir, current.resolved
    log = setup.config.logging
    trainer = setup.trainer
    every = max(1, log.checkpoint_every)
    # The chunks end at each multiple of checkpoint_every, histogram_every, image_every and
    # evaluation.every, so that each is logged at its own steps.
    cadences = [
        c for c in (every, log.histogram_every, log.image_every, setup.config.evaluation.every) if c
    ]
    while not trainer.done:
        before = trainer.step
        chunk = min((before // c + 1) * c for c in cadences) - before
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
        step = trainer.step
        if trainer.done or step // every > before // every:
            current.checkpoint()
        if trainer.done:  # the final histograms and images follow below
            break
        if log.histogram_every and step // log.histogram_every > before // log.histogram_every:
            logger.histograms(trainer.named_parameters(), step)
        if log.image_every and step // log.image_every > before // log.image_every:
            for name, image in pictures(setup, trainer.fit(steps=0)).items():
                logger.image(f"images/{name}", image, step)
        each = setup.config.evaluation.every
        if each and step // each > before // each:
            logger.scalars(step, evaluate(setup, trainer.fit(steps=0), collect=False).metrics)
    result = trainer.fit(steps=0)
    evaluation = evaluate(setup, result)
    logger.scalars(trainer.step, evaluation.metrics)
    final = {k: v for k, v in result.metrics.items() if not k.startswith("time/")}
    last = trainer.history[-1] if trainer.history else {}
    logger.scalars(trainer.step, {k: v for k, v in final.items() if k not in last})
    if evaluation.skipped:
        logger.text("eval/skipped", _markdown_table(evaluation.skipped, ("metric", "why")))
    estimates = estimation(setup, result)
    warnings = [*result.warnings, *evaluation.warnings]
    if estimates is not None:
        warnings += estimates.warnings
        estimates.write(run_dir)
        logger.scalars(trainer.step, estimates.scalars())
        logger.text("estimates", "```\n" + estimates.tables[0].format() + "\n```")
    if warnings:
        logger.text("warnings", "\n".join(f"- {w}" for w in warnings))
    if "eval/trap_states" in evaluation.metrics:
        cfg = setup.config.evaluation
        traps = {
            "reach_threshold": cfg.reach_threshold,
            "max_length": cfg.max_length,
            "states": evaluation.trap_states,
        }
        atomic_write_text(run_dir / layout.TRAP_STATES, json.dumps(traps, indent=1) + "\n")
    if log.histogram_every:
        logger.histograms(trainer.named_parameters(), trainer.step)
    figures = {**pictures(setup, result), **trainer.figures()}
    if estimates is not None:
        figures.update(estimates.figures)
    for name, image in figures.items():
        logger.image(f"images/{name}", image, trainer.step)
        save_png(run_dir / layout.figure(name), image)
    hp_metrics = {k: v for k, v in {**final, **evaluation.metrics}.items() if math.isfinite(v)}
    logger.hparams(_hparams(resolved), hp_metrics, trainer.step)
    if result.reward is not None:
        atomic_torch_save(run_dir / layout.REWARD, result.reward.detach().cpu())
    atomic_torch_save(run_dir / layout.POLICY, result.policy.detach().cpu())
    _save_parameters(trainer, run_dir)
    summary = {
        "steps": trainer.step,
        "converged": bool(result.converged),
        "status": result.status,
        **final,
        **evaluation.metrics,
        "skipped": evaluation.skipped,
        "warnings": warnings,
        **({} if estimates is None else estimates.summary()),
    }
    atomic_write_text(
        run_dir / layout.METRICS, json.dumps(summary, indent=2, sort_keys=True) + "\n"
    )
    return summary
