"""One run from a config: build the parts, train, evaluate, write the run directory.

    config ──► build(): world, expert, demonstrations, features, reward model, trainer
           ──► run(): trainer.fit() in chunks, checkpoint.pt, TensorBoard, evaluation,
               metrics.json, reward.pt, policy.pt

Everything that can be wrong with a config is found by :func:`build`, before anything is
written. ``python train.py CONFIG`` and ``torch-irl train CONFIG`` call :func:`main`.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import yaml

from torch_irl.config import (
    WORLD_BUILDERS,
    ConfigError,
    ExperimentConfig,
    config_to_dict,
    load_config,
    parse_config,
    read_yaml,
)
from torch_irl.data import Demonstrations, rollout
from torch_irl.envs import World, from_gymnasium
from torch_irl.envs.file import load_world
from torch_irl.envs.render import render_world
from torch_irl.features import coordinate_features, one_hot_features, state_action_one_hot
from torch_irl.files import atomic_torch_save, atomic_write_text
from torch_irl.logger import RunLogger
from torch_irl.mdp import TabularMDP
from torch_irl.metrics import (
    expected_return,
    expected_value_difference,
    negative_log_likelihood,
    policy_agreement,
    reward_correlation,
    success_rate,
)
from torch_irl.planning import soft_value_iteration, state_visitation, value_iteration
from torch_irl.rewards import LinearReward, MLPReward
from torch_irl.trainers import TrainingDiverged
from torch_irl.trainers.registry import TRAINERS, Trainer, TrainerInputs

__all__ = [
    "CHECKPOINT_VERSION",
    "Setup",
    "build",
    "default_run_dir",
    "evaluate",
    "main",
    "run",
    "train_main",
]

#: Version of checkpoint.pt.
CHECKPOINT_VERSION = 1


@dataclass
class Setup:
    """The parts of a run, built from its config."""

    config: ExperimentConfig
    world: World
    learner_mdp: TabularMDP
    features: torch.Tensor
    expert_policy: torch.Tensor
    train_demos: Demonstrations
    validation_demos: Demonstrations | None
    model: torch.nn.Module
    trainer: Trainer


def _seeded(config: ExperimentConfig, offset: int) -> torch.Generator:
    return torch.Generator().manual_seed(config.seed * 1000 + offset)


def _build_world(config: ExperimentConfig, dtype: torch.dtype) -> World:
    kind, params = config.world.kind, dict(config.world.params)
    try:
        if kind == "file":
            return load_world(params["path"], dtype=dtype)
        if kind == "gymnasium":
            try:
                import gymnasium
            except ImportError:
                raise ConfigError(
                    "world.kind: gymnasium worlds need the 'gymnasium' extra "
                    "(pip install -e '.[gymnasium]')"
                ) from None
            try:
                env = gymnasium.make(params["id"], **params["kwargs"])
            except Exception as err:
                raise ConfigError(f"world.id: cannot make {params['id']!r}: {err}") from None
            return from_gymnasium(
                env, discount=params["discount"], horizon=params["horizon"], dtype=dtype
            )
        builder = WORLD_BUILDERS[kind]
        if kind in ("objectworld", "drone", "random"):
            params["generator"] = _seeded(config, 1)
        return builder(**params, dtype=dtype)
    except FileNotFoundError as err:
        raise ConfigError(f"world.path: {err}") from None
    except ConfigError:
        raise
    except (TypeError, ValueError) as err:
        raise ConfigError(f"world: {err}") from None


def _features(config: ExperimentConfig, world: World) -> torch.Tensor:
    kind = config.features.kind
    mdp = world.mdp
    if kind == "default":
        f = world.features
    elif kind == "one_hot":
        f = one_hot_features(mdp.n_states, dtype=mdp.dtype)
    elif kind == "state_action_one_hot":
        f = state_action_one_hot(mdp.n_states, mdp.n_actions, dtype=mdp.dtype)
    elif kind == "coordinates":
        if world.coords is None:
            raise ConfigError(f"features.kind: {world.name} has no grid coordinates")
        f = coordinate_features(world.coords, dtype=mdp.dtype)
    else:
        key = f"{kind}_features"
        if key not in world.info:
            raise ConfigError(f"features.kind: {kind!r} features exist only in objectworld")
        f = world.info[key]
    f = f.to(mdp.dtype)
    if config.features.normalize:
        flat = f.reshape(-1, f.shape[-1])
        low, span = flat.min(0).values, flat.max(0).values - flat.min(0).values
        f = (f - low) / torch.where(span > 0, span, torch.ones_like(span))
    return f


def _learner_mdp(config: ExperimentConfig, mdp: TabularMDP) -> TabularMDP:
    learner = config.learner
    if learner.discount is None and learner.horizon is None:
        return mdp
    horizon: Any = "keep" if learner.horizon is None else (learner.horizon or None)
    try:
        return mdp.replace(discount=learner.discount, horizon=horizon)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"learner: {err}") from None


def _expert_policy(config: ExperimentConfig, world: World) -> torch.Tensor:
    expert = config.expert
    if expert.policy == "optimal":
        return value_iteration(world.mdp, world.true_reward).policy
    res = soft_value_iteration(world.mdp, world.true_reward, temperature=expert.temperature)
    if not res.converged:
        raise ConfigError(
            f"expert.temperature: soft value iteration of the world does not converge at "
            f"temperature {expert.temperature} (for a shortest path the entropy bonus must "
            "not pay for wandering); lower it or use policy: optimal"
        )
    return res.policy


def _demos(
    config: ExperimentConfig, world: World, policy: torch.Tensor
) -> tuple[Demonstrations, Demonstrations | None]:
    expert = config.expert
    if expert.demos_file is not None:
        path = Path(expert.demos_file)
        try:
            demos = Demonstrations.load(path, mdp=world.mdp)
        except (FileNotFoundError, ValueError) as err:
            raise ConfigError(f"expert.demos_file: {err}") from None
    else:
        length = expert.max_length or world.mdp.horizon or 100
        demos = rollout(
            world.mdp, policy, expert.n_demos, max_length=length, generator=_seeded(config, 2)
        )
    if expert.validation_fraction == 0:
        return demos, None
    try:
        return demos.split(expert.validation_fraction, generator=_seeded(config, 3))
    except ValueError as err:
        raise ConfigError(f"expert.validation_fraction: {err}") from None


def _model(config: ExperimentConfig, n_features: int, dtype: torch.dtype) -> torch.nn.Module:
    r = config.reward
    gen = _seeded(config, 4)
    try:
        if r.model == "linear":
            return LinearReward(
                n_features, bias=r.bias, init_scale=r.init_scale, generator=gen, dtype=dtype
            )
        return MLPReward(
            n_features, r.hidden_sizes, activation=r.activation, generator=gen, dtype=dtype
        )
    except ValueError as err:
        raise ConfigError(f"reward: {err}") from None


def build(config: ExperimentConfig, *, logger: Any = None) -> Setup:
    """Build every part of a run (nothing is written).

    Raises:
        ConfigError: any problem with the config's values or files, with its key path.
    """
    try:
        return _build(config, logger)
    except ConfigError as err:
        raise ConfigError(f"{config.source}: {err}") from None


def _build(config: ExperimentConfig, logger: Any) -> Setup:
    dtype = getattr(torch, config.dtype)
    if config.device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"device: {config.device!r} requested but CUDA is not available")
    try:
        device = torch.device(config.device)
    except RuntimeError as err:
        raise ConfigError(f"device: {err}") from None
    world = _build_world(config, dtype)
    expert = _expert_policy(config, world)
    train, validation = _demos(config, world, expert)
    learner = _learner_mdp(config, world.mdp)
    if learner.horizon is not None and train.max_length > learner.horizon:
        raise ConfigError(
            f"learner.horizon: demonstrations have up to {train.max_length} decisions, more "
            f"than the learner's horizon {learner.horizon}"
        )
    features = _features(config, world)
    model = _model(config, features.shape[-1], dtype).to(device)
    entry = TRAINERS[config.trainer.name]
    inputs = TrainerInputs(
        mdp=learner.to(device=device),
        features=features.to(device),
        reward_model=model,
        demos=train,
        logger=logger,
        generator=_seeded(config, 5),
    )
    try:
        trainer = entry.build(inputs, config.trainer.config)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"trainer: {err}") from None
    return Setup(config, world, learner, features, expert, train, validation, model, trainer)


# ------------------------------------------------------------------------------ evaluation
def _evaluation_policy(setup: Setup, reward: torch.Tensor, policy: torch.Tensor) -> torch.Tensor:
    """The learned policy on the world's own MDP: the trainer's, when the learner's MDP is
    the world's; otherwise the greedy policy of the learned reward on the world."""
    if setup.learner_mdp is setup.world.mdp:
        return policy.cpu()
    return value_iteration(setup.world.mdp, reward.cpu()).policy


def _episode_limit(setup: Setup, policy: torch.Tensor) -> int:
    """The evaluation step limit, capped by a time-indexed policy's horizon."""
    limit = setup.config.evaluation.max_length
    return min(limit, policy.shape[0]) if policy.ndim == 3 else limit


def evaluate(setup: Setup, reward: torch.Tensor, policy: torch.Tensor) -> dict[str, float]:
    """The ``eval/`` metrics (docs/logging.md)."""
    world, cfg = setup.world, setup.config.evaluation
    mdp, true = world.mdp, world.true_reward
    reward = reward.detach().cpu()
    acting = _evaluation_policy(setup, reward, policy.detach())
    out: dict[str, float] = {
        "eval/evd": expected_value_difference(mdp, true, reward),
        "eval/reward_correlation": reward_correlation(true, reward, mdp=mdp),
        "eval/policy_agreement": policy_agreement(acting, setup.expert_policy, mdp=mdp),
        "eval/expected_return": expected_return(mdp, true, acting),
        "eval/expert_return": expected_return(mdp, true, setup.expert_policy),
    }
    expert_visits = state_visitation(mdp, setup.expert_policy)
    out["eval/policy_agreement_weighted"] = policy_agreement(
        acting, setup.expert_policy, mdp=mdp, weights=expert_visits
    )
    if not (mdp.horizon is None and mdp.discount == 1.0):
        out["eval/evd_soft"] = expected_value_difference(
            mdp, true, reward, soft=True, temperature=cfg.temperature
        )
    if setup.validation_demos is not None:
        log_policy = policy.detach().cpu().clamp_min(1e-12).log()
        out["eval/nll_validation"] = negative_log_likelihood(log_policy, setup.validation_demos)
    if bool(mdp.terminal.any()):
        failure = world.info.get("failure")
        for prefix, pol in (("eval/", acting), ("eval/expert_", setup.expert_policy)):
            stats = success_rate(
                mdp,
                pol,
                n_episodes=cfg.n_episodes,
                max_length=_episode_limit(setup, pol),
                generator=_seeded(setup.config, 6),
                failure=failure,
            )
            out[f"{prefix}success_rate"] = stats.success_rate
            out[f"{prefix}episode_length"] = stats.mean_length
            if stats.mean_failures is not None:
                out[f"{prefix}failures"] = stats.mean_failures
    return out


def _images(
    setup: Setup, logger: RunLogger, reward: torch.Tensor, policy: torch.Tensor, step: int
) -> None:
    world = setup.world
    if world.coords is None or world.layout is None:
        return
    acting = _evaluation_policy(setup, reward.cpu(), policy.detach())
    layers = [0, 1] if world.coords.shape[1] == 3 else [0]

    def per_state(r: torch.Tensor) -> torch.Tensor:
        if r.ndim == 1:
            return r
        return r.masked_fill(~world.mdp.allowed, float("-inf")).max(-1).values

    demos = rollout(
        world.mdp,
        acting,
        10,
        max_length=_episode_limit(setup, acting),
        generator=_seeded(setup.config, 7),
    )
    for layer in layers:
        suffix = f"_carrying{layer}" if len(layers) > 1 else ""
        for tag, r in (("true_reward", world.true_reward), ("learned_reward", reward.cpu())):
            logger.image(
                f"images/{tag}{suffix}",
                render_world(
                    world,
                    values=per_state(r),
                    policy=acting,
                    carrying=layer,
                    title=tag.replace("_", " "),
                ),
                step,
            )
        logger.image(
            f"images/trajectories{suffix}",
            render_world(
                world,
                policy=acting,
                trajectories=demos,
                carrying=layer,
                title="learned policy: 10 rollouts",
            ),
            step,
        )


# ------------------------------------------------------------------------------------ run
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


def _markdown_table(flat: dict[str, Any]) -> str:
    rows = "\n".join(f"| `{k}` | `{v}` |" for k, v in flat.items())
    return "| key | value |\n|---|---|\n" + rows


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
        if state.get("config") != resolved:
            raise ConfigError(
                f"{run_dir / 'config.yaml'} no longer matches the checkpoint's config"
            )
    setup = build(config)  # seeded: the same world, demonstrations and initial model
    if state is not None:
        setup.trainer.load_state_dict(state["trainer"])
    total = getattr(getattr(setup.trainer, "config", None), "max_steps", 0)
    logger = RunLogger(
        run_dir / "tensorboard" if config.logging.tensorboard else None,
        total_steps=total,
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
            logger.histograms(setup.model, step)
        if log.image_every and step // log.image_every > before // log.image_every:
            result = trainer.fit(steps=0)
            _images(setup, logger, result.reward, result.policy, step)
    result = trainer.fit(steps=0)
    metrics = evaluate(setup, result.reward, result.policy)
    logger.scalars(trainer.step, metrics)
    if log.histogram_every:
        logger.histograms(setup.model, trainer.step)
    _images(setup, logger, result.reward, result.policy, trainer.step)
    final = {k: v for k, v in (trainer.history[-1] if trainer.history else {}).items()}
    hp_metrics = {k: v for k, v in {**final, **metrics}.items() if math.isfinite(v)}
    logger.hparams(_flat(resolved), hp_metrics, trainer.step)
    atomic_torch_save(run_dir / "reward.pt", result.reward.cpu())
    atomic_torch_save(run_dir / "policy.pt", result.policy.cpu())
    summary = {
        "steps": trainer.step,
        "converged": bool(getattr(result, "converged", False)),
        **{k: v for k, v in final.items() if not k.startswith("time/")},
        **metrics,
    }
    atomic_write_text(
        run_dir / "metrics.json", json.dumps(summary, indent=2, sort_keys=True) + "\n"
    )
    return summary


# ------------------------------------------------------------------------------------ CLI
def _parser() -> argparse.ArgumentParser:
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


def train_main(argv: Sequence[str] | None = None) -> int:
    """``train.py`` / ``torch-irl train``: returns the exit status (2 for a config error)."""
    args = _parser().parse_args(argv)
    try:
        if args.resume is not None:
            if args.config is not None or args.overrides or args.run_dir is not None:
                raise ConfigError(
                    "--resume DIR takes its config from DIR/config.yaml; give no "
                    "config, --set or --run-dir with it"
                )
            path = args.resume / "config.yaml"
            config = parse_config(read_yaml(path), source=str(path))
            run_dir = args.resume
        else:
            if args.config is None:
                raise ConfigError("give a config file (or --resume DIR)")
            config = load_config(args.config, args.overrides)
            run_dir = args.run_dir or default_run_dir(config)
        summary = run(config, run_dir, resume=args.resume is not None)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except TrainingDiverged as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(f"run directory: {run_dir}")
    for key in sorted(k for k in summary if k.startswith("eval/")):
        print(f"  {key:32s} {summary[key]:.6g}")
    print(f"  steps {summary['steps']}, converged {summary['converged']}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``torch-irl``: the console script (subcommand ``train``)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: torch-irl train CONFIG [--set KEY=VALUE ...] [--run-dir DIR] [--resume DIR]")
        return 0 if argv else 2
    if argv[0] != "train":
        print(f"error: unknown command {argv[0]!r}; the command is 'train'", file=sys.stderr)
        return 2
    return train_main(argv[1:])
