"""Experiment configuration: strict YAML → typed, frozen dataclasses.

This is the edge of the library: nothing below ``config`` and ``experiment`` reads a config.
Every key is checked: an unknown key is an error listing the valid keys and the closest match,
a value of the wrong type or out of range is an error naming the file and the key path
(``trainer.lr``), and overrides from the command line (``--set trainer.lr=0.1``) go through the
same checks. Every kind a config can name is declared once, in its registry, with its keys:
a trainer's in its config dataclass (``torch_irl.trainers.registry``), a world's as its
builder's keyword arguments or a config dataclass (``torch_irl.envs.registry``), a feature
map's and a reward model's as a config dataclass (``torch_irl.envs.feature_registry``,
``torch_irl.rewards.registry``). Errors carry their key path (:class:`ConfigError`'s
``key``): a dataclass's check raises a ``FieldError`` naming its field, which the reader
prefixes with the section's path.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import math
import re
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import torch
import yaml

from torch_irl.envs.feature_registry import FEATURES
from torch_irl.envs.feature_registry import SHARED_KEYS as FEATURE_KEYS
from torch_irl.envs.registry import WORLDS
from torch_irl.fieldtypes import (
    FieldError,
    check_choice,
    check_field_types,
    check_value,
    require,
    short_repr,
    short_text,
    type_hints,
)
from torch_irl.kinds import config_fields
from torch_irl.rewards.registry import REWARDS
from torch_irl.rewards.registry import SHARED_KEYS as REWARD_KEYS
from torch_irl.trainers.registry import TRAINERS

__all__ = [
    "MAX_YAML_DEPTH",
    "MAX_YAML_NODES",
    "ConfigError",
    "CounterfactualConfig",
    "DataConfig",
    "EvaluationConfig",
    "ExperimentConfig",
    "ExpertConfig",
    "FeaturesConfig",
    "InferenceConfig",
    "LearnerConfig",
    "LoggingConfig",
    "RewardConfig",
    "TrainerSection",
    "TransferWorldConfig",
    "WorldConfig",
    "apply_overrides",
    "config_to_dict",
    "is_plain_name",
    "keyed",
    "load_config",
    "parse_config",
    "parse_yaml",
    "read_yaml",
]


class ConfigError(ValueError):
    """A configuration problem: where it is and what is wrong.

    ``str(err)`` is ``"{source}: {key}: {reason}"``, leaving out the parts that are None.

    Attributes:
        reason: what is wrong.
        key: the key path (``trainer.lr``, ``reward.hidden_sizes[1]``), or None for a
            problem of the whole config or file.
        source: the config file (or ``--set``, ``<dict>``), or None where not known yet.
    """

    def __init__(self, reason: str, *, key: str | None = None, source: str | None = None):
        super().__init__(reason)
        self.reason, self.key, self.source = reason, key, source

    def __str__(self) -> str:
        return ": ".join(p for p in (self.source, self.key, self.reason) if p is not None)

    def located(self, source: str) -> ConfigError:
        """The same error, read from ``source``."""
        located = copy.copy(self)
        located.source = source
        return located


def keyed(err: FieldError, section: str = "") -> ConfigError:
    """The :class:`ConfigError` of a field's error, its key below ``section``."""
    return ConfigError(err.reason, key=f"{section}.{err.key}" if section else err.key)


def is_plain_name(name: object) -> bool:
    """Whether ``name`` names a directory inside another and nothing else: a non-empty
    string, neither ``.`` nor ``..``, without ``/``, ``\\`` or NUL (run and sweep names)."""
    return (
        isinstance(name, str)
        and name not in ("", ".", "..")
        and not any(c in name for c in "/\\\0")
    )


# ------------------------------------------------------------------------------ schema
@dataclass(frozen=True)
class WorldConfig:
    """The world (section ``world``).

    Attributes:
        kind: a registered world kind (``torch_irl.envs.registry.WORLDS``).
        params: the other keys of the section: the keyword arguments of the world's builder
            (``torch_irl.envs.gridworld`` etc.; see docs/worlds/), and for a generated map
            (objectworld, drone, random) ``seed``, the map's seed (null: the run's seed; map
            k is the builder's world with ``generator=torch.Generator().manual_seed(k)``);
            for ``gymnasium`` ``id``, ``kwargs``, ``discount``, ``horizon``, for ``file``
            ``path`` (a world ``.npz``, relative to the config file).
    """

    kind: str = "gridworld"
    params: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_field_types(self)
        check_choice(self.kind, list(WORLDS), "kind")


@dataclass(frozen=True)
class LearnerConfig:
    """How the learner's MDP differs from the world's (section ``learner``).

    Attributes:
        discount: the discount the learner plans and counts visitation with (None: the
            world's).
        horizon: the learner's horizon, e.g. the demonstrations' length (None: the world's;
            0: infinite).
    """

    discount: float | None = None
    horizon: int | None = None

    def __post_init__(self) -> None:
        check_field_types(self)
        require(
            self.discount is None or 0.0 <= self.discount <= 1.0,
            "discount",
            f"must lie in [0, 1], got {self.discount}",
        )
        require(
            self.horizon is None or self.horizon >= 0,
            "horizon",
            f"must be >= 0 (0: infinite), got {self.horizon}",
        )


@dataclass(frozen=True)
class ExpertConfig:
    """The expert and its demonstrations (section ``expert``).

    Attributes:
        policy: ``optimal`` (value iteration on the true reward) or ``soft`` (soft-optimal).
        temperature: τ of the soft expert.
        n_demos: number of demonstrations to sample.
        max_length: decisions per demonstration (None: the world's horizon, else 100).
        demos_file: load demonstrations from this ``.npz`` (relative to the config file;
            the run's ``config.yaml`` stores it resolved) instead of sampling.
        validation_fraction: share of the demonstrations held out for evaluation (0: none).
    """

    policy: Literal["optimal", "soft"] = "soft"
    temperature: float = 1.0
    n_demos: int = 64
    max_length: int | None = None
    demos_file: str | None = None
    validation_fraction: float = 0.2

    def __post_init__(self) -> None:
        check_field_types(self)
        require(self.temperature > 0, "temperature", f"must be positive, got {self.temperature}")
        require(self.n_demos >= 1, "n_demos", f"must be >= 1, got {self.n_demos}")
        require(
            self.max_length is None or self.max_length >= 1,
            "max_length",
            f"must be >= 1, got {self.max_length}",
        )
        require(
            0.0 <= self.validation_fraction < 1.0,
            "validation_fraction",
            f"must lie in [0, 1), got {self.validation_fraction}",
        )


def _configs(kinds: Mapping[str, Any]) -> Callable[[], dict[str, Any]]:
    """The default configs of the kinds that have one, by kind."""
    return lambda: {name: k.config() for name, k in kinds.items() if k.config is not None}


@dataclass(frozen=True)
class FeaturesConfig:
    """The features the trainer reads (section ``features``).

    Attributes:
        kind: a registered feature kind (``torch_irl.envs.feature_registry.FEATURES``).
        normalize: scale every feature column to [0, 1].
        configs: the config of every kind that has one, by kind (``kernel``:
            ``KernelFeaturesConfig``): its fields are keys of the section too, read whatever
            the kind (not a key).
    """

    kind: str = "default"
    normalize: bool = False
    configs: Mapping[str, Any] = field(default_factory=_configs(FEATURES))

    def __post_init__(self) -> None:
        check_field_types(self)
        check_choice(self.kind, list(FEATURES), "kind")

    @property
    def config(self) -> Any:
        """The chosen kind's config (None for a kind without one)."""
        return self.configs.get(self.kind)


@dataclass(frozen=True)
class RewardConfig:
    """The reward model (section ``reward``).

    Attributes:
        model: a registered reward kind (``torch_irl.rewards.registry.REWARDS``).
        configs: the config of every kind that has one, by kind (``linear``:
            ``LinearRewardConfig``, ``mlp``: ``MLPRewardConfig``): its fields are keys of the
            section too, read whatever the model (not a key).
    """

    model: str = "linear"
    configs: Mapping[str, Any] = field(default_factory=_configs(REWARDS))

    def __post_init__(self) -> None:
        check_field_types(self)
        check_choice(self.model, list(REWARDS), "model")

    @property
    def config(self) -> Any:
        """The chosen model's config (None for a kind without one)."""
        return self.configs.get(self.model)


@dataclass(frozen=True)
class TrainerSection:
    """The trainer (section ``trainer``).

    Attributes:
        name: a registered trainer (``maxent``, ``lp_irl``, ``abbeel_ng``,
            ``apprenticeship``, ``sarsa``, ``q_learning``).
        config: its hyper-parameters: the other keys of the section, checked against the
            trainer's config dataclass (``MaxEntConfig`` for ``maxent``, ...).
    """

    name: str = "maxent"
    config: Any = None


# ------------------------------------------------------ evaluation.transfer (changed worlds)
#: The name of the run's own world among the transfer rows (not a changed world's name).
IN_DOMAIN = "in_domain"


@dataclass(frozen=True)
class TransferWorldConfig:
    """A changed world that a learned reward is transferred to (an item of
    ``evaluation.transfer``; docs/concepts/reward_transfer.md).

    Attributes:
        name: names the world in the metrics (``eval/transfer/<name>/evd``): letters,
            digits, ``_``, ``-`` and ``.``; not ``in_domain`` (the run's own world).
        world: keys of the run's ``world`` section to change (e.g. ``slip``, ``wind``,
            ``seed``, ``layout`` for a moved goal), checked like the section itself; the
            kind stays the run's, and the changed world must have the run's states,
            actions and feature shape.
    """

    name: str
    world: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_field_types(self)
        require(
            re.fullmatch(r"[A-Za-z0-9_][A-Za-z0-9_.-]*", self.name) is not None,
            "name",
            f"must be letters, digits, '_', '-' or '.' (a metric tag), got {short_repr(self.name)}",
        )
        require(self.name != IN_DOMAIN, "name", f"{IN_DOMAIN!r} names the run's own world")
        require(
            "kind" not in self.world,
            "world",
            "a changed world keeps the run's kind (leave out 'kind')",
        )


@dataclass(frozen=True)
class EvaluationConfig:
    """Final evaluation (section ``evaluation``).

    Attributes:
        n_episodes: episodes sampled for the success rate and expected return estimates.
        max_length: step limit of those episodes.
        temperature: τ of the soft expected value difference.
        every: also evaluate every this many trainer steps, so that the ``eval/`` metrics
            are curves in TensorBoard (0: only at the end).
        reach_threshold: a non-terminal state from which the learned policy reaches a
            terminal state (the goal) with a lower probability within ``max_length`` steps
            is a trap state (``eval/reach_share``, ``trap_states.json``).
        transfer: changed worlds (each ``{name, world}``, keys below) on which the learned
            reward is planned, or a policy learner's policy run unchanged, and scored
            against that world's optimum (``eval/transfer/<name>/...``, ``transfer.png``).
    """

    n_episodes: int = 1000
    max_length: int = 200
    temperature: float = 1.0
    every: int = 0
    reach_threshold: float = 0.5
    transfer: tuple[TransferWorldConfig, ...] = ()

    def __post_init__(self) -> None:
        check_field_types(self)
        names = [t.name for t in self.transfer]
        require(
            len(set(names)) == len(names), "transfer", f"names must differ, got {', '.join(names)}"
        )
        require(self.n_episodes >= 1, "n_episodes", f"must be >= 1, got {self.n_episodes}")
        require(self.max_length >= 1, "max_length", f"must be >= 1, got {self.max_length}")
        require(self.temperature > 0, "temperature", f"must be positive, got {self.temperature}")
        require(self.every >= 0, "every", f"must be >= 0, got {self.every}")
        require(
            0.0 < self.reach_threshold <= 1.0,
            "reach_threshold",
            f"must lie in (0, 1], got {self.reach_threshold}",
        )


@dataclass(frozen=True)
class LoggingConfig:
    """Outputs (section ``logging``).

    Attributes:
        tensorboard: write TensorBoard events.
        checkpoint_every: write ``checkpoint.pt`` every this many steps (and at the end).
        image_every: log reward and policy images every this many steps (0: at the end).
        histogram_every: log parameter histograms every this many steps (0: never).
        progress: show a progress bar when the output is a terminal.
    """

    tensorboard: bool = True
    checkpoint_every: int = 25
    image_every: int = 0
    histogram_every: int = 25
    progress: bool = True

    def __post_init__(self) -> None:
        check_field_types(self)
        require(
            self.checkpoint_every >= 1,
            "checkpoint_every",
            f"must be >= 1, got {self.checkpoint_every}",
        )
        require(self.image_every >= 0, "image_every", f"must be >= 0, got {self.image_every}")
        require(
            self.histogram_every >= 0,
            "histogram_every",
            f"must be >= 0, got {self.histogram_every}",
        )


@dataclass(frozen=True)
class DataConfig:
    """Behaviour data: a panel instead of demonstrations sampled from an expert (section
    ``data``; docs/concepts/panel_data.md, docs/algorithms/maximum_likelihood.md).

    With ``path`` set or ``simulate`` true, the run's data are a panel (one row per unit and
    period), the learner's transitions are estimated from it (``transitions``), and the
    trainer is given the panel (the ``mle`` trainer fits every row's choice) and its
    segments as demonstrations (every other trainer). Otherwise the section is unused.

    Attributes:
        path: a panel file, CSV or Parquet (relative to the config file; the run's
            ``config.yaml`` stores it resolved); it takes precedence over ``simulate``.
        simulate: simulate a panel from the world's soft-optimal policy at
            ``expert.temperature`` (the data-generating process of a discrete choice model).
        n_units, n_periods: the simulated panel's size.
        unit, time, action: the file's column names.
        state: the state column, or several columns mapped to one index by ``grid``.
        grid: the sizes of the ``state`` columns (row-major index), for several columns.
        min_periods: the fewest rows a unit may have.
        transitions: how the learner's transitions are estimated: ``frequency`` (observed
            successor frequencies, ``torch_irl.estimate_transitions``), ``structured``
            (the world's own estimator, e.g. the bus engine's pooled mileage increments) or
            ``known`` (the world's transitions, not estimated).
        smoothing: frequency: additive (Dirichlet) smoothing α per cell of the support.
        support: frequency: the smoothing's support, the successors seen after the action
            anywhere (``action``) or all states (``all``).
        unobserved: frequency: what to do with (s, a) pairs never observed: ``error``,
            ``uniform``, ``stay`` or ``disallow``.
        resample: draw the panel's units with replacement, seeded by the run's ``seed``: a
            bootstrap replicate, so that a sweep over seeds of a config with a panel file is
            a bootstrap (the sweep's ``sd`` of an estimate is its bootstrap standard error).
    """

    path: str | None = None
    simulate: bool = False
    n_units: int = 100
    n_periods: int = 120
    unit: str = "unit"
    time: str = "time"
    state: str | tuple[str, ...] = "state"
    action: str = "action"
    grid: tuple[int, ...] | None = None
    min_periods: int = 2
    transitions: Literal["frequency", "structured", "known"] = "frequency"
    smoothing: float = 0.0
    support: Literal["action", "all"] = "action"
    unobserved: Literal["error", "uniform", "stay", "disallow"] = "error"
    resample: bool = False

    def __post_init__(self) -> None:
        check_field_types(self)
        require(self.n_units >= 1, "n_units", f"must be >= 1, got {self.n_units}")
        require(self.n_periods >= 1, "n_periods", f"must be >= 1, got {self.n_periods}")
        require(self.min_periods >= 1, "min_periods", f"must be >= 1, got {self.min_periods}")
        require(self.smoothing >= 0, "smoothing", f"must be >= 0, got {self.smoothing}")

    @property
    def active(self) -> bool:
        """Whether the run's data are a panel (a file or a simulation)."""
        return self.path is not None or self.simulate


@dataclass(frozen=True)
class InferenceConfig:
    """Standard errors of an estimate (section ``inference``; the ``mle`` trainer).

    Attributes:
        methods: the covariance estimators tabulated (``hessian``, ``bhhh``, ``sandwich``,
            ``cluster``: clustered by unit); the first is the one printed and logged.
        level: the intervals' confidence level.
        bootstrap: replicates of a bootstrap over units, refitting the whole estimator
            (first stage included) on each (0: none; a ``bootstrap`` row joins the table).
    """

    methods: tuple[Literal["hessian", "bhhh", "sandwich", "cluster"], ...] = (
        "hessian",
        "bhhh",
        "sandwich",
        "cluster",
    )
    level: float = 0.95
    bootstrap: int = 0

    def __post_init__(self) -> None:
        check_field_types(self)
        require(len(self.methods) > 0, "methods", "must list at least one estimator")
        require(0.0 < self.level < 1.0, "level", f"must lie in (0, 1), got {self.level}")
        require(
            self.bootstrap == 0 or self.bootstrap >= 2,
            "bootstrap",
            f"must be 0 or >= 2 replicates, got {self.bootstrap}",
        )


@dataclass(frozen=True)
class CounterfactualConfig:
    """Counterfactuals of a fitted model (section ``counterfactuals``; the ``mle`` trainer;
    ``torch_irl.inference.counterfactual``).

    Attributes:
        parameter: the estimated parameter to change (a name of the estimate table, e.g.
            ``RC``; null: no counterfactuals).
        scale: the factors it is multiplied by, one counterfactual each (1: the estimate).
        world: world keys to change as well (e.g. ``increments`` for other dynamics): the
            counterfactual then runs on the world built with them.
        action: the action whose long-run rate is drawn against the parameter (the bus
            engine's replacements: ``1``).
    """

    parameter: str | None = None
    scale: tuple[float, ...] = (0.5, 0.75, 1.0, 1.25, 1.5, 2.0)
    world: Mapping[str, Any] = field(default_factory=dict)
    action: int = 1

    def __post_init__(self) -> None:
        check_field_types(self)
        require(len(self.scale) > 0, "scale", "must list at least one factor")
        require(
            all(math.isfinite(v) for v in self.scale),
            "scale",
            f"must be finite numbers, got {list(self.scale)}",
        )
        require(self.action >= 0, "action", f"must be >= 0, got {self.action}")


@dataclass(frozen=True)
class ExperimentConfig:
    """A whole run.

    Attributes:
        name: the run's name (default: the config file's stem).
        seed: seeds the demonstrations, the model and evaluation, and a generated world's
            map (unless `world.seed` names it: map k is drawn from generator seed k).
        device: ``cpu`` or ``cuda``.
        dtype: ``float64`` or ``float32``.
        world, learner, expert, data, features, reward, trainer, evaluation, inference,
            counterfactuals, logging: the sections.
        source: where the config was read from (not a key).
    """

    name: str = "run"
    seed: int = 0
    device: str = "cpu"
    dtype: Literal["float64", "float32"] = "float64"
    world: WorldConfig = field(default_factory=WorldConfig)
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    expert: ExpertConfig = field(default_factory=ExpertConfig)
    data: DataConfig = field(default_factory=DataConfig)
    features: FeaturesConfig = field(default_factory=FeaturesConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    trainer: TrainerSection = field(default_factory=TrainerSection)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)
    inference: InferenceConfig = field(default_factory=InferenceConfig)
    counterfactuals: CounterfactualConfig = field(default_factory=CounterfactualConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)
    source: str = field(default="<dict>", compare=False)

    def __post_init__(self) -> None:
        check_field_types(self)
        require(0 <= self.seed < 2**32, "seed", f"must be an integer in [0, 2^32), got {self.seed}")
        require(
            re.fullmatch(r"cpu|cuda(:\d+)?|mps", self.device) is not None,
            "device",
            f"must be 'cpu', 'cuda', 'cuda:N' or 'mps', got {short_repr(self.device)}",
        )
        # The name becomes a directory under runs/: a name, not a path.
        require(
            is_plain_name(self.name),
            "name",
            f"a run name must be a plain name (no '/', '\\' or '..'), got {short_repr(self.name)}",
        )


_SECTIONS = {
    "learner": LearnerConfig,
    "expert": ExpertConfig,
    "data": DataConfig,
    "features": FeaturesConfig,
    "reward": RewardConfig,
    "evaluation": EvaluationConfig,
    "inference": InferenceConfig,
    "counterfactuals": CounterfactualConfig,
    "logging": LoggingConfig,
}
_TOP_KEYS = ["name", "seed", "device", "dtype", "world", *_SECTIONS, "trainer"]


# ---------------------------------------------------------------------------- checking
def _check_keys(data: Mapping[str, Any], valid: Sequence[str], where: str) -> None:
    for key in data:
        if key not in valid:
            name = short_text(str(key))
            close = difflib.get_close_matches(name, valid, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ConfigError(
                f"unknown key{hint} (valid keys: {', '.join(valid)})",
                key=f"{where}.{name}" if where else name,
            )


def _mapping(value: Any, where: str) -> Mapping[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ConfigError(f"expected a mapping of keys, got {short_repr(value)}", key=where)
    return value


def _checked(value: Any, annotation: Any, key: str) -> Any:
    """``value`` read from a file, checked against ``annotation`` (:func:`check_value`; a
    list of config dataclasses, such as ``evaluation.transfer``, item by item)."""
    args = typing.get_args(annotation)
    if typing.get_origin(annotation) is tuple and len(args) == 2 and args[1] is Ellipsis:
        item = args[0]
        if dataclasses.is_dataclass(item) and isinstance(item, type):
            if not isinstance(value, list | tuple):
                raise ConfigError(f"expected a list, got {short_repr(value)}", key=key)
            return tuple(
                _dataclass_from(item, _mapping(v, f"{key}[{i}]"), f"{key}[{i}]")
                for i, v in enumerate(value)
            )
    try:
        return check_value(value, annotation, key, parse=True)
    except FieldError as err:
        raise keyed(err) from None


def _dataclass_from(cls: type, data: Mapping[str, Any], where: str) -> Any:
    """Build a frozen dataclass from a mapping, checking keys, types and __post_init__."""
    _check_keys(data, [f.name for f in dataclasses.fields(cls)], where)
    hints = type_hints(cls)
    values = {k: _checked(v, hints[k], f"{where}.{k}") for k, v in data.items()}
    try:
        return cls(**values)
    except FieldError as err:
        raise keyed(err, where) from err


def _kind_section(
    data: Mapping[str, Any],
    where: str,
    cls: type,
    kinds: Mapping[str, Any],
    shared: Sequence[str],
) -> Any:
    """A section that picks a kind (``shared[0]``) beside keys of every kind's config
    dataclass (flat: ``features: {kind: kernel, waypoint_every: 3}``); each kind's config
    is read from its own fields, whatever the kind."""
    hints = type_hints(cls)
    own = {name: config_fields(k.config) for name, k in kinds.items()}
    _check_keys(data, [*shared, *(f for names in own.values() for f in names)], where)
    values = {k: _checked(data[k], hints[k], f"{where}.{k}") for k in shared if k in data}
    configs = {
        name: _dataclass_from(
            kinds[name].config, {k: v for k, v in data.items() if k in names}, where
        )
        for name, names in own.items()
        if kinds[name].config is not None
    }
    try:
        return cls(**values, configs=configs)
    except FieldError as err:
        raise keyed(err, where) from err


def _world_from(data: Mapping[str, Any]) -> WorldConfig:
    data = dict(data)
    kind = data.pop("kind", "gridworld")
    try:
        check_choice(kind, list(WORLDS), "kind")
    except FieldError as err:
        raise keyed(err, "world") from None
    keys, defaults = WORLDS[kind].keys()
    _check_keys(data, ["kind", *keys], "world")
    missing = [k for k in keys if k not in data and k not in defaults]
    if missing:
        raise ConfigError(f"{kind} needs key(s) {', '.join(missing)}", key="world")
    params = {k: _checked(v, keys[k], f"world.{k}") for k, v in data.items()}
    return WorldConfig(kind=kind, params={**defaults, **params})


def _trainer_from(data: Mapping[str, Any]) -> TrainerSection:
    data = dict(data)
    name = data.pop("name", "maxent")
    if not isinstance(name, str) or name not in TRAINERS:
        close = difflib.get_close_matches(short_text(str(name)), list(TRAINERS), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ConfigError(
            f"unknown trainer {short_repr(name)}{hint}; registered: {', '.join(TRAINERS)}",
            key="trainer.name",
        )
    config = _dataclass_from(TRAINERS[name].config, data, "trainer")
    return TrainerSection(name=name, config=config)


def parse_config(data: Mapping[str, Any] | None, *, source: str = "<dict>") -> ExperimentConfig:
    """Check a config mapping (as read from YAML) and return the typed config.

    Raises:
        ConfigError: the first problem found, prefixed by ``source`` and the key path.
    """
    try:
        data = _mapping(data, "config")
        _check_keys(data, _TOP_KEYS, "")
        hints = type_hints(ExperimentConfig)
        top = {
            k: _checked(data[k], hints[k], k)
            for k in ("name", "seed", "device", "dtype")
            if k in data
        }
        sections = {name: _section_from(name, _mapping(data.get(name), name)) for name in _SECTIONS}
        world = _world_from(_mapping(data.get("world"), "world"))
        trainer = _trainer_from(_mapping(data.get("trainer"), "trainer"))
    except ConfigError as err:
        raise err.located(source) from None
    if "name" not in top:
        top["name"] = Path(source).stem if source != "<dict>" else "run"
    if source != "<dict>":  # file paths are relative to the config file; store them resolved
        base = Path(source).resolve().parent
        paths = WORLDS[world.kind].paths
        if paths:
            params = {k: str(base / v) if k in paths else v for k, v in world.params.items()}
            world = WorldConfig(kind=world.kind, params=params)
        expert = sections["expert"]
        if expert.demos_file is not None:
            sections["expert"] = dataclasses.replace(
                expert, demos_file=str(base / expert.demos_file)
            )
        panel = sections["data"]
        if panel.path is not None:
            sections["data"] = dataclasses.replace(panel, path=str(base / panel.path))
    try:
        return ExperimentConfig(**top, world=world, trainer=trainer, source=source, **sections)
    except FieldError as err:
        raise keyed(err).located(source) from None


def _section_from(name: str, data: Mapping[str, Any]) -> Any:
    if name == "features":
        return _kind_section(data, name, FeaturesConfig, FEATURES, FEATURE_KEYS)
    if name == "reward":
        return _kind_section(data, name, RewardConfig, REWARDS, REWARD_KEYS)
    return _dataclass_from(_SECTIONS[name], data, name)


def _unshared(value: Any, source: str) -> Any:
    """A copy of nested mappings and lists in which no container is reached twice: what an
    alias repeats is copied at each place; other values as they are (deep-copied).

    Raises:
        ConfigError: a container inside itself (a recursive structure), or more than
            :data:`MAX_YAML_NODES` values once the repeated parts are copied (a parsed
            document is within that bound; a mapping built in Python that repeats one
            object inside itself level after level may not be).
    """
    count = 0

    def copied(node: Any, path: frozenset[int]) -> Any:
        nonlocal count
        count += 1
        if count > MAX_YAML_NODES:
            raise ConfigError(
                f"more than {MAX_YAML_NODES:,} values once the parts it repeats are copied",
                source=source,
            )
        if not isinstance(node, dict | list):
            return copy.deepcopy(node)
        if id(node) in path:
            raise ConfigError(
                "a mapping or list contains itself (a recursive structure)", source=source
            )
        path = path | {id(node)}
        if isinstance(node, dict):
            return {k: copied(v, path) for k, v in node.items()}
        return [copied(v, path) for v in node]

    return copied(value, frozenset())


def apply_overrides(data: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Apply ``key.path=value`` overrides (values parsed as YAML) to a raw config mapping.

    The mapping is copied first, and each override's value, each place of it a copy of its
    own: a YAML alias (``a: &x {...}``, ``b: *x``) parses to one object in both places, and
    an override of ``a.k`` changes ``a`` alone (``copy.deepcopy`` would keep the two one
    object).

    Raises:
        ConfigError: an override without ``=``, an empty key, a path through a non-mapping,
            or a mapping that contains itself or repeats itself past
            :data:`MAX_YAML_NODES` values.
    """
    out = _unshared(dict(data), "<dict>")
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError("expected key.path=value", source=f"--set {short_repr(item)}")
        parts = key.strip().split(".")
        node = out
        for i, part in enumerate(parts[:-1]):
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(
                    f"{'.'.join(parts[: i + 1])} is not a section", source=f"--set {key}"
                )
            node = child
        try:
            value = parse_yaml(text)
        except yaml.YAMLError as err:
            raise ConfigError(
                f"the value {short_repr(text)} is not valid YAML ({short_text(str(err))})",
                source=f"--set {short_text(key)}",
            ) from None
        except ValueError as err:  # too large
            raise ConfigError(str(err), source=f"--set {short_text(key)}") from None
        node[parts[-1]] = _unshared(value, f"--set {short_text(key)}")
    return out


#: The most nodes a YAML document may expand to, an alias counted at the full size of what it
#: repeats. A config has a few hundred; eight anchors of nine aliases each (a 1 KB file)
#: expand to 9⁸ ≈ 4·10⁷, which no reader should build.
MAX_YAML_NODES = 100_000
#: The deepest nesting of a YAML document (a config nests four or five levels; the readers
#: and checks after the parser recurse, and fail a few hundred levels down).
MAX_YAML_DEPTH = 100


def _measure(root: yaml.Node, limit: int) -> tuple[int, int] | None:
    """(nodes, depth) of the document ``root`` once its aliases are expanded (nodes at most
    ``limit + 1``: counting stops there), or None when an alias repeats a node inside
    itself (a recursive structure). Each distinct node is visited once."""
    sizes: dict[int, tuple[int, int]] = {}
    open_nodes: set[int] = set()  # the nodes whose children are being counted: the path
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, counted = stack.pop()
        children: list[yaml.Node] = []
        if isinstance(node, yaml.SequenceNode):
            children = list(node.value)
        elif isinstance(node, yaml.MappingNode):
            children = [n for pair in node.value for n in pair]
        if counted:
            open_nodes.discard(id(node))
            below = [sizes[id(c)] for c in children]
            sizes[id(node)] = (
                min(limit + 1, 1 + sum(n for n, _ in below)),
                1 + max((d for _, d in below), default=0),
            )
            continue
        if id(node) in sizes:
            continue
        open_nodes.add(id(node))
        stack.append((node, True))
        for child in children:
            if id(child) in open_nodes:
                return None
            if id(child) not in sizes:
                stack.append((child, False))
    return sizes[id(root)]


def parse_yaml(text: str) -> Any:
    """Parse one YAML document safely (``yaml.SafeLoader``), refusing one that expands past
    :data:`MAX_YAML_NODES` nodes, nests deeper than :data:`MAX_YAML_DEPTH` or repeats itself:
    the composed node graph is measured, every alias at the size of what it repeats, before
    any Python value is built.

    Raises:
        yaml.YAMLError: invalid YAML.
        ValueError: too many nodes once expanded, too deep, or a recursive alias.
    """
    loader = yaml.SafeLoader(text)
    try:
        try:
            node = loader.get_single_node()
        except RecursionError:  # the parser recurses once per level
            raise ValueError(f"the YAML nests deeper than {MAX_YAML_DEPTH} levels") from None
        if node is None:
            return None
        measured = _measure(node, MAX_YAML_NODES)
        if measured is None:
            raise ValueError("an alias repeats a node inside itself (a recursive structure)")
        size, depth = measured
        if size > MAX_YAML_NODES:
            raise ValueError(
                f"the YAML expands to more than {MAX_YAML_NODES:,} nodes once its aliases are "
                "expanded (anchors repeated inside anchors); a config is far smaller"
            )
        if depth > MAX_YAML_DEPTH:
            raise ValueError(f"the YAML nests {depth} levels deep, more than {MAX_YAML_DEPTH}")
        return loader.construct_document(node)
    finally:
        loader.dispose()


def read_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML mapping (with :func:`parse_yaml`'s bounds on its size and depth).

    Raises:
        ConfigError: a missing file, invalid YAML (with its line number), a document too
            large or too deep once its aliases are expanded, or not a mapping.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError("no such config file", source=str(path))
    try:
        data = parse_yaml(path.read_text(encoding="utf-8"))
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark
        line = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "unknown line"
        raise ConfigError(f"invalid YAML at {line}: {err.problem}", source=str(path)) from None
    except yaml.YAMLError as err:
        raise ConfigError(f"invalid YAML: {short_text(str(err))}", source=str(path)) from None
    except ValueError as err:  # too large, or not UTF-8
        raise ConfigError(str(err), source=str(path)) from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError("the top level must be a mapping of sections", source=str(path))
    return data


def load_config(path: str | Path, overrides: Sequence[str] = ()) -> ExperimentConfig:
    """Read, override and check a YAML config file.

    Raises:
        ConfigError: naming the file (or ``--set``) and the key path.
    """
    data = apply_overrides(read_yaml(path), overrides)
    return parse_config(data, source=str(path))


def config_to_dict(config: ExperimentConfig) -> dict[str, Any]:
    """The resolved config (every key, defaults filled) as plain YAML-able data."""

    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, Mapping):
            return {k: plain(v) for k, v in value.items()}
        if isinstance(value, tuple | list):
            return [plain(v) for v in value]
        if isinstance(value, torch.Tensor):
            return value.tolist()
        return value

    out = {k: plain(getattr(config, k)) for k in ("name", "seed", "device", "dtype")}
    out["world"] = {"kind": config.world.kind, **plain(config.world.params)}
    for name in _SECTIONS:
        section = plain(getattr(config, name))
        for kind_config in section.pop("configs", {}).values():  # features, reward: flat
            section.update(kind_config)
        out[name] = section
    out["trainer"] = {"name": config.trainer.name, **plain(config.trainer.config)}
    return out
