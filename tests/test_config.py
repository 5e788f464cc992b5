"""Strict configs: errors name the file and key path; the CLI exits 2 and writes nothing."""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path

import pytest
import torch

from torch_irl.config import (
    ConfigError,
    apply_overrides,
    config_to_dict,
    load_config,
    parse_config,
    parse_yaml,
)
from torch_irl.envs import World
from torch_irl.experiment import train_main
from torch_irl.fieldtypes import FieldError, require
from torch_irl.mdp import TabularMDP
from torch_irl.trainers import MaxEntConfig

ROOT = Path(__file__).resolve().parents[1]
GRID = ROOT / "configs" / "gridworld_maxent.yaml"
BASE = """
world:
  kind: gridworld
  layout: ["S..", "..G"]
trainer:
  name: maxent
  lr: 0.1
"""


def _write(tmp_path, text, name="c.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_defaults_fill_what_a_config_leaves_out(tmp_path):
    config = load_config(_write(tmp_path, BASE))
    assert config.name == "c" and config.seed == 0
    assert config.trainer.config == MaxEntConfig(lr=0.1)
    assert config.world.params["slip"] == 0.0 and config.world.params["layout"] == ["S..", "..G"]
    again = parse_config(config_to_dict(config), source="x")
    assert config_to_dict(again) == config_to_dict(config)


@pytest.mark.parametrize(
    "text, match",
    [
        (
            BASE + "  lrr: 0.1\n",
            r"trainer\.lrr: unknown key; did you mean 'lr'\? \(valid keys: planner,",
        ),
        (BASE + "evaluaton: {}\n", r"evaluaton: unknown key; did you mean 'evaluation'"),
        (BASE.replace("lr: 0.1", "lr: fast"), r"trainer\.lr: expected a number, got 'fast'"),
        (BASE.replace("lr: 0.1", "lr: -1"), r"trainer\.lr: must be a positive number"),
        (
            BASE + "  optimizer: adamm\n",
            r"trainer\.optimizer: must name a torch\.optim optimizer: unknown optimizer 'adamm'",
        ),
        (BASE.replace("name: maxent", "name: maxnet"), r"did you mean 'maxent'"),
        (BASE + "seed: one\n", r"seed: expected an integer"),
        (
            BASE + "expert:\n  policy: best\n",
            r"expert\.policy: 'best' is not one of 'optimal', 'soft'",
        ),
        (BASE + "world2: 1\n", "unknown key"),
        (
            BASE.replace("kind: gridworld", "kind: gridwrld"),
            r"world\.kind: 'gridwrld' is not one of",
        ),
        (
            BASE.replace("  layout", "  slipp: 0.1\n  layout"),
            r"world\.slipp: unknown key; did you mean 'slip'",
        ),
        (
            "world:\n  kind: random\n",
            r"world: random needs key\(s\) n_states, n_actions, branching",
        ),
        (
            BASE + "reward:\n  hidden_sizes: [8, x]\n",
            r"reward\.hidden_sizes\[1\]: expected an integer",
        ),
        (BASE + "logging: 3\n", r"logging: expected a mapping"),
        (BASE + "logging:\n  checkpoint_every: 0\n", r"logging\.checkpoint_every: must be >= 1"),
        (BASE + "evaluation:\n  n_episodes: 0\n", r"evaluation\.n_episodes: must be >= 1"),
        (BASE + "expert:\n  validation_fraction: 1.5\n", r"expert\.validation_fraction: must"),
        (BASE + "expert:\n  n_demos: 0\n", r"expert\.n_demos: must be >= 1"),
        (BASE + "learner:\n  discount: 2\n", r"learner\.discount: must lie in \[0, 1\]"),
        (BASE + "reward:\n  hidden_sizes: [0]\n", r"reward\.hidden_sizes: must be positive"),
    ],
)
def test_bad_configs_name_the_file_and_key(tmp_path, text, match):
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError, match=match) as info:
        load_config(path)
    assert str(info.value).startswith(str(path))


def test_invalid_yaml_gives_its_line(tmp_path):
    path = _write(tmp_path, "world:\n  kind: gridworld\n  layout: [\n")
    with pytest.raises(ConfigError, match=r"invalid YAML at line 4"):
        load_config(path)
    with pytest.raises(ConfigError, match="no such config file"):
        load_config(tmp_path / "missing.yaml")
    with pytest.raises(ConfigError, match="top level must be a mapping"):
        load_config(_write(tmp_path, "- 1\n- 2\n", "list.yaml"))


def test_overrides_go_through_the_same_checks(tmp_path):
    path = _write(tmp_path, BASE)
    config = load_config(path, ["trainer.lr=0.5", "expert.n_demos=7", "world.slip=0.2"])
    assert config.trainer.config.lr == 0.5 and config.expert.n_demos == 7
    assert config.world.params["slip"] == 0.2
    with pytest.raises(ConfigError, match=r"trainer\.lrr: unknown key"):
        load_config(path, ["trainer.lrr=0.5"])
    with pytest.raises(ConfigError, match=r"trainer\.lr: expected a number"):
        load_config(path, ["trainer.lr=[1, 2]"])
    with pytest.raises(ConfigError, match=r"expected key\.path=value"):
        load_config(path, ["trainer.lr"])
    with pytest.raises(ConfigError, match=r"trainer\.lr\.x: trainer\.lr is not a section"):
        load_config(path, ["trainer.lr.x=1"])


def test_an_override_changes_only_the_key_it_names_not_the_aliases_of_its_section():
    # A YAML alias repeats a mapping; the parsed document holds one object in both places.
    # An override of one place must not reach the other (nor the document it was given).
    data = parse_yaml("a: &x {k: 1, inner: {m: 1}}\nb: *x\nc: [*x, *x]\n")
    assert data["a"] is data["b"]  # (the premise: the parser shares the mapping)
    out = apply_overrides(data, ["a.k=2", "b.inner.m=3"])
    assert out["a"] == {"k": 2, "inner": {"m": 1}}
    assert out["b"] == {"k": 1, "inner": {"m": 3}}
    assert out["c"] == [{"k": 1, "inner": {"m": 1}}] * 2
    assert data == {"a": {"k": 1, "inner": {"m": 1}}, "b": data["a"], "c": [data["a"]] * 2}
    assert data["a"] == {"k": 1, "inner": {"m": 1}}
    assert out["c"][0] is not out["c"][1]
    # An alias inside an override's own value, and a merge key's shared inner mapping.
    out = apply_overrides({}, ["a={x: &y {k: 1}, z: *y}", "a.x.k=2"])
    assert out == {"a": {"x": {"k": 2}, "z": {"k": 1}}}
    merged = parse_yaml("base: &b {inner: {m: 1}}\nrun:\n  <<: *b\n  n: 2\n")
    out = apply_overrides(merged, ["run.inner.m=5"])
    assert out["base"] == {"inner": {"m": 1}} and out["run"] == {"inner": {"m": 5}, "n": 2}
    looped: dict = {"a": {}}
    looped["a"]["b"] = looped  # (a mapping built in Python may contain itself)
    with pytest.raises(ConfigError, match="<dict>: a mapping or list contains itself"):
        apply_overrides(looped, ["a.k=1"])
    doubled: dict = {"v": 1}  # (or repeat one object level after level: 2^40 places)
    for _ in range(40):
        doubled = {"l": doubled, "r": doubled}
    with pytest.raises(ConfigError, match="more than 100,000 values"):
        apply_overrides({"a": doubled}, ["a.v=1"])


@pytest.mark.parametrize(
    "text, args, match",
    [
        (BASE + "  lrr: 0.1\n", [], r"trainer\.lrr: unknown key"),
        (BASE, ["--set", "trainer.max_steps=-3"], "trainer.max_steps: must be >= 0"),
        (
            BASE.replace("  layout", "  slip: 2.0\n  layout"),
            [],
            r"world: slip must lie in \[0, 1\]",
        ),
        (
            BASE.replace("  layout", "  goal_reward: .nan\n  layout"),
            [],
            r"world: goal_reward must be finite, got nan",
        ),
        (
            BASE + "expert:\n  demos_file: nowhere.npz\n",
            [],
            r"expert\.demos_file: no demonstration file",
        ),
        ("world:\n  kind: file\n  path: none.npz\n", [], r"world\.path: no world file"),
        (BASE + "device: cuda\n", [], "CUDA is not available"),
    ],
)
def test_cli_config_errors_exit_2_without_traceback_or_output(
    tmp_path, text, args, match, capsys, monkeypatch
):
    """``train.py``'s main, in this process (the script around it, run as a subprocess,
    exits with its status: tests/test_yaml_bounds.py)."""
    import re

    monkeypatch.chdir(tmp_path)  # (where a default runs/ would be made)
    path = _write(tmp_path, text)
    status = train_main([str(path), "--run-dir", str(tmp_path / "run"), *args])
    out = capsys.readouterr()
    assert status == 2, out.err
    assert out.out == "" and out.err.count("\n") == 1, out.err  # (one line, no traceback)
    assert re.search(match, out.err), out.err
    assert out.err.startswith(f"error: {path}") or "--set" in out.err
    assert not (tmp_path / "run").exists() and not (tmp_path / "runs").exists()


def test_a_generated_map_is_named_by_its_seed_everywhere():
    """Map k of a config is the builder's world from generator seed k: the run's seed by
    default (seed 0: the default map), or world.seed."""
    from torch_irl.envs import drone_world, objectworld
    from torch_irl.experiment import build

    def built(seed, world):
        expert = {"policy": "optimal", "n_demos": 10, "max_length": 20}
        return build(parse_config({"seed": seed, "world": world, "expert": expert})).world

    def map_k(k):
        return torch.Generator().manual_seed(k)

    assert built(0, {"kind": "drone"}).layout == drone_world().layout  # the default map
    assert built(2, {"kind": "drone"}).layout == drone_world(generator=map_k(2)).layout
    assert built(7, {"kind": "drone", "seed": 1}).layout == drone_world(generator=map_k(1)).layout
    small = {"kind": "objectworld", "grid_size": 8}
    ours = built(3, small)
    theirs = objectworld(8, generator=map_k(3))
    assert torch.equal(ours.true_reward, theirs.true_reward)
    with pytest.raises(ConfigError, match=r"world\.seed"):
        parse_config({"world": {"kind": "drone", "seed": "one"}})
    with pytest.raises(ConfigError, match="unknown key"):
        parse_config({"world": {"kind": "gridworld", "seed": 1}})  # not a generated world


def test_a_saved_config_of_the_flat_sections_loads_the_same():
    """A saved config.yaml lists every key of the features and reward sections flat, those of
    kinds other than the chosen one too; it loads and is written back unchanged."""
    features = {
        "kind": "default",
        "normalize": True,
        "waypoint_every": 3,
        "waypoints": None,
        "encoding": "index",
        "kernel_c": None,
        "layer_gap": None,
    }
    reward = {
        "model": "mlp",
        "bias": False,
        "init_scale": 0.0,
        "hidden_sizes": [8, 4],
        "activation": "tanh",
    }
    config = parse_config({"features": features, "reward": reward})
    out = config_to_dict(config)
    assert out["features"] == features and list(out["features"]) == list(features)
    assert out["reward"] == reward and list(out["reward"]) == list(reward)
    assert config.features.configs["kernel"].waypoint_every == 3
    assert config.reward.config.hidden_sizes == (8, 4)  # the chosen model's
    with pytest.raises(ConfigError, match=r"features\.waypoint_every: must be >= 1"):
        parse_config({"features": {"kind": "one_hot", "waypoint_every": 0}})


def test_errors_carry_their_key_path_and_source(tmp_path):
    import pickle

    from torch_irl.config import ExpertConfig, FeaturesConfig

    path = _write(tmp_path, BASE + "reward:\n  model: mlp\n  hidden_sizes: [8, x]\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    err = info.value
    assert (err.source, err.key, err.reason) == (
        str(path),
        "reward.hidden_sizes[1]",
        "expected an integer, got 'x'",
    )
    again = pickle.loads(pickle.dumps(err))  # errors cross process boundaries in sweeps
    assert (again.key, again.source, str(again)) == (err.key, err.source, str(err))
    with pytest.raises(ConfigError) as info:
        load_config(_write(tmp_path, BASE, "base.yaml"), ["trainer.lr=-1"])
    assert info.value.key == "trainer.lr"
    with pytest.raises(FieldError) as field_info:  # a section built in Python
        ExpertConfig(n_demos=0)
    assert (field_info.value.key, str(field_info.value)) == (
        "n_demos",
        "n_demos must be >= 1, got 0",
    )
    with pytest.raises(FieldError, match=r"kind 'kernal' is not one of .* \(did you mean 'kernel'"):
        FeaturesConfig(kind="kernal")


@pytest.mark.parametrize(
    "annotation, value, parsed, in_python",
    [
        (int, 3, 3, 3),
        (int, True, TypeError, TypeError),
        (float, 2, 2.0, 2),
        (float, "1e-3", 1e-3, TypeError),  # YAML 1.1 reads 1e-3 as a string
        (bool, 1, TypeError, TypeError),
        (int | None, None, None, None),
        (tuple[int, ...], [1, 2], (1, 2), TypeError),  # lists are read as tuples
        (tuple[int, ...], (1, 2.5), TypeError, TypeError),
        (typing.Literal["a", "b"], "c", ValueError, "c"),  # Literal: the dataclass's to check
        (dict[str, typing.Any], {"x": 1}, {"x": 1}, {"x": 1}),
        (str | tuple[str, ...], ["a", "b"], ("a", "b"), TypeError),
    ],
)
def test_one_checker_reads_files_and_checks_python_values(annotation, value, parsed, in_python):
    """check_value reads a file's values (parse) and checks values set in Python, one walk of
    the annotation: a refusal there is a FieldError (a TypeError for a wrong type)."""
    from torch_irl.fieldtypes import FieldError, check_value

    for parse, expected in ((True, parsed), (False, in_python)):
        if isinstance(expected, type) and issubclass(expected, Exception):
            with pytest.raises(expected) as info:
                check_value(value, annotation, "key", parse=parse)
            assert isinstance(info.value, FieldError) and info.value.key.startswith("key")
        else:
            out = check_value(value, annotation, "key", parse=parse)
            assert out == expected and type(out) is type(expected)


@dataclasses.dataclass(frozen=True)
class _LineKeys:
    """The keys of a line world.

    Attributes:
        length: cells on the line.
    """

    length: int = 3


def _line(*, length: int, dtype: torch.dtype) -> World:
    if length < 2:
        raise FieldError("length", f"must be >= 2, got {length}")
    cells = torch.arange(length)
    moves = torch.stack([(cells - 1).clamp(min=0), (cells + 1).clamp(max=length - 1)], 1)
    mdp = TabularMDP(
        moves[..., None],
        torch.ones(length, 2, 1, dtype=dtype),
        torch.full((length,), 1.0 / length, dtype=dtype),
        discount=0.5,
    )
    reward = (cells == length - 1).to(dtype)
    return World("line", mdp, reward, torch.eye(length, dtype=dtype))


@dataclasses.dataclass(frozen=True)
class _ScaledKeys:
    """The keys of scaled one-hot features.

    Attributes:
        scale: the one-hot features' value.
    """

    scale: float = 1.0

    def __post_init__(self) -> None:
        require(self.scale > 0, "scale", f"must be positive, got {self.scale}")


@dataclasses.dataclass(frozen=True)
class _ConstantKeys:
    """The keys of a constant reward.

    Attributes:
        value: the reward of every state.
    """

    value: float = 0.0


class _Constant(torch.nn.Module):
    def __init__(self, value: float, dtype: torch.dtype) -> None:
        super().__init__()
        self.value = torch.nn.Parameter(torch.tensor(value, dtype=dtype))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.value * torch.ones(features.shape[:-1], dtype=features.dtype)


@pytest.fixture
def toy_kinds():
    """A world (keys from a config dataclass), a feature map and a reward model, registered
    for one test."""
    from unittest import mock

    from torch_irl.envs.feature_registry import FEATURES, FeatureKind, register_features
    from torch_irl.envs.registry import WORLDS, WorldKind, register_world
    from torch_irl.rewards.registry import REWARDS, RewardKind, register_reward

    with mock.patch.dict(WORLDS), mock.patch.dict(FEATURES), mock.patch.dict(REWARDS):
        register_world("line", WorldKind(_line, declares=_LineKeys))
        register_features(
            "scaled",
            FeatureKind(
                lambda world, c: c.scale * torch.eye(world.mdp.n_states, dtype=world.mdp.dtype),
                _ScaledKeys,
                doc="scaled one-hot",
            ),
        )
        register_reward(
            "constant",
            RewardKind(
                lambda n, c, *, generator, dtype: _Constant(c.value, dtype),
                _ConstantKeys,
                doc="one value",
            ),
        )
        yield


def test_a_registered_kind_is_read_checked_built_and_documented(toy_kinds):
    """One entry per kind: the reader, the experiment and the reference take it from there."""
    import importlib.util

    from torch_irl.experiment import build

    data = {
        "world": {"kind": "line", "length": 4},
        "features": {"kind": "scaled", "scale": 2.0},
        "reward": {"model": "constant", "value": 0.5},
        "expert": {"policy": "optimal", "n_demos": 4, "max_length": 5},
        "trainer": {"name": "maxent", "max_steps": 1},
    }
    config = parse_config(data)
    setup = build(config)
    assert setup.world.mdp.n_states == 4 and torch.equal(setup.features, 2 * torch.eye(4).double())
    assert setup.model(setup.features).tolist() == [0.5] * 4
    out = config_to_dict(config)
    assert out["world"] == {"kind": "line", "length": 4}
    assert out["features"]["scale"] == 2.0 and out["reward"]["value"] == 0.5
    assert config_to_dict(parse_config(out)) == out
    for bad, match in [
        (
            {"world": {"kind": "line", "lenght": 4}},
            r"world\.lenght: unknown key; did you mean 'length'",
        ),
        ({"world": {"kind": "line", "length": 1}}, r"world\.length: must be >= 2, got 1"),
        ({"features": {"kind": "scaled", "scale": 0}}, r"features\.scale: must be positive"),
        ({"reward": {"model": "constant", "value": "x"}}, r"reward\.value: expected a number"),
        ({"reward": {"model": "constnt"}}, r"reward\.model: 'constnt' is not one of .*'constant'"),
    ]:
        with pytest.raises(ConfigError, match=match):
            build(parse_config({**data, **bad}))
    spec = importlib.util.spec_from_file_location(
        "make_config_reference", ROOT / "docs" / "scripts" / "make_config_reference.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    page = module.reference()
    assert "### `kind: line`\n" in page and "| `length` | int | `3` | cells on the line. |" in page
    assert "### `kind: scaled` (`_ScaledKeys`)" in page and "`scaled`: scaled one-hot" in page
    assert "### `model: constant` (`_ConstantKeys`)" in page


def test_registries_refuse_a_taken_name_or_key(toy_kinds):
    from torch_irl.envs.feature_registry import FeatureKind, register_features
    from torch_irl.envs.registry import WorldKind, register_world
    from torch_irl.rewards.registry import RewardKind, register_reward

    with pytest.raises(ValueError, match="registered already"):
        register_world("line", WorldKind(_line, declares=_LineKeys))
    with pytest.raises(ValueError, match=r"key\(s\) scale are taken"):
        register_features("scaled_again", FeatureKind(lambda w, c: w.features, _ScaledKeys))
    with pytest.raises(ValueError, match="not an identifier"):
        register_reward("no good", RewardKind(lambda n, c, *, generator, dtype: None))


def test_a_run_name_is_a_name_not_a_path(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert train_main([str(GRID), "--set", "name=../../x"]) == 2
    assert "name: a run name must be a plain name" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_yaml_float_spellings_are_accepted(tmp_path):
    text = GRID.read_text().replace("lr: 0.1", "lr: 1e-3")
    path = tmp_path / "c.yaml"
    path.write_text(text)
    assert load_config(path).trainer.config.lr == 1e-3
    assert load_config(GRID, ["trainer.lr=2E-2"]).trainer.config.lr == 0.02


#: For every registered trainer, values its config refuses: (keys set, the key refused).
BAD_TRAINER_VALUES = {
    "maxent": [
        ({"lr": -1.0}, "lr"),
        ({"temperature": 0.0}, "temperature"),
        ({"l2": -0.5}, "l2"),
        ({"grad_clip": 0.0}, "grad_clip"),
        ({"max_steps": -1}, "max_steps"),
        ({"planner_tol": ".nan"}, "planner_tol"),
        ({"divergence_factor": 1.0}, "divergence_factor"),
        ({"reward_limit": 0.0}, "reward_limit"),
        ({"optimizer": "adamm"}, "optimizer"),
        ({"solver": "newton", "gradient": "unrolled"}, "solver"),
    ],
    "apprenticeship": [
        ({"bounds": "[]"}, "bounds"),
        ({"lambdas": "[2.0, 1.0]"}, "lambdas"),
        ({"max_bound": 0.5}, "max_bound"),
        ({"n_lambdas": 0}, "n_lambdas"),
        ({"lambda_ratio": 1.0}, "lambda_ratio"),
        ({"validation_fraction": 0.0}, "validation_fraction"),
        ({"tol": 0.0}, "tol"),
        ({"extend_path": -1}, "extend_path"),
    ],
    "lp_irl": [({"r_max": 0.0}, "r_max"), ({"l1": -1.0}, "l1"), ({"max_states": 0}, "max_states")],
    "abbeel_ng": [
        ({"epsilon": -1.0}, "epsilon"),
        ({"max_steps": -1}, "max_steps"),
        ({"planner_tol": 0.0}, "planner_tol"),
    ],
    "mle": [
        ({"max_steps": 0}, "max_steps"),
        ({"tol": 0.0}, "tol"),
        ({"temperature": ".inf"}, "temperature"),
        ({"planner_max_iters": 0}, "planner_max_iters"),
    ],
    "sarsa": [
        ({"epsilon": 2.0}, "epsilon"),
        ({"alpha": 0.0}, "alpha"),
        ({"n_parallel": 0}, "n_parallel"),
        ({"episodes_per_step": 0}, "episodes_per_step"),
    ],
    "q_learning": [({"q_init": ".nan"}, "q_init"), ({"expert_q": "-.inf"}, "expert_q")],
}


def test_every_registered_trainer_is_covered_by_the_bad_values():
    from torch_irl.trainers.registry import TRAINERS

    assert set(BAD_TRAINER_VALUES) == set(TRAINERS)


@pytest.mark.parametrize(
    "name, values, key",
    [(n, v, k) for n, cases in BAD_TRAINER_VALUES.items() for v, k in cases],
)
def test_a_bad_trainer_value_is_keyed_by_its_field(tmp_path, name, values, key):
    """The key comes from the config's FieldError (no message is parsed); built in Python,
    the same config raises that FieldError, still a ValueError, its text ``key reason``."""
    from torch_irl.trainers.registry import TRAINERS

    lines = "".join(f"  {k}: {v}\n" for k, v in values.items())
    text = BASE.replace("  name: maxent\n  lr: 0.1\n", f"  name: {name}\n{lines}")
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    err = info.value
    assert err.key == f"trainer.{key}", str(err)
    assert str(err) == f"{path}: trainer.{key}: {err.reason}"
    python = {k: yaml_value(v) for k, v in values.items()}
    with pytest.raises(ValueError) as direct:  # library users catching ValueError still do
        TRAINERS[name].config(**python)
    assert isinstance(direct.value, FieldError) and direct.value.key == key
    assert str(direct.value) == f"{key} {err.reason}"


def yaml_value(text):
    """A value as YAML reads it (``.nan``, ``[2.0, 1.0]``), as a config dataclass takes it."""
    import yaml

    value = yaml.safe_load(str(text))
    return tuple(value) if isinstance(value, list) else value
