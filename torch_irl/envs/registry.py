"""The world registry: the worlds a config can name, their keys and how each is built.

A world kind plugs in with one entry, ``register_world("name", WorldKind(build))``, or a
line in :data:`WORLDS` for the package's own: the config reads the section ``world`` against
the kind's keys (a builder function's keyword arguments, or a config dataclass's fields),
and the experiment calls :meth:`WorldKind.make`. Nothing else in the package knows a world's
name.
"""

from __future__ import annotations

import dataclasses
import inspect
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import torch

from torch_irl.envs.bus_engine import bus_engine
from torch_irl.envs.drone import drone_world
from torch_irl.envs.file import load_world
from torch_irl.envs.gridworld import gridworld
from torch_irl.envs.gym import from_gymnasium
from torch_irl.envs.objectworld import objectworld
from torch_irl.envs.random import random_mdp
from torch_irl.envs.world import World
from torch_irl.fieldtypes import FieldError, short_repr, short_text, type_hints
from torch_irl.kinds import add_kind

__all__ = [
    "MAP_SEED",
    "WORLDS",
    "FileWorldConfig",
    "GymnasiumWorldConfig",
    "WorldKind",
    "declared_keys",
    "register_world",
]

#: The key that names a generated world's map: the builder's generator is seeded with it
#: (null: the run's ``seed``), so that map k is ``builder(generator=manual_seed(k))``.
MAP_SEED = "seed"


def declared_keys(
    declaration: Callable[..., Any] | type, *, internal: tuple[str, ...] = ()
) -> tuple[dict[str, Any], dict[str, Any]]:
    """(annotations, defaults) of the keys a function or dataclass declares: a dataclass's
    fields, or a function's arguments but ``internal`` ones; a key without a default is
    required (absent from the defaults)."""
    hints = type_hints(declaration)
    if dataclasses.is_dataclass(declaration):
        keys, defaults = {}, {}
        for f in dataclasses.fields(declaration):
            keys[f.name] = hints[f.name]
            if f.default is not dataclasses.MISSING:
                defaults[f.name] = f.default
            elif f.default_factory is not dataclasses.MISSING:
                defaults[f.name] = f.default_factory()
        return keys, defaults
    params = inspect.signature(declaration).parameters
    keys = {n: hints[n] for n in params if n not in internal}
    defaults = {
        n: p.default
        for n, p in params.items()
        if n in keys and p.default is not inspect.Parameter.empty
    }
    return keys, defaults


@dataclass(frozen=True)
class WorldKind:
    """A world a config can name.

    Attributes:
        build: ``build(**keys, dtype=dtype)`` → :class:`World`, given the kind's keys (and,
            for a generated world, ``generator``); raises ``ValueError`` or ``TypeError`` for
            values it refuses, :class:`FieldError` for one naming its key.
        declares: what declares the keys: a function whose keyword arguments they are (by
            default ``build`` itself) or a config dataclass whose fields they are; its
            docstring's ``Args:`` or ``Attributes:`` documents them in the reference.
        internal: the builder's arguments that a config does not set (the experiment passes
            ``dtype`` and ``generator``).
        paths: keys naming files, relative to the config file (stored resolved).
    """

    build: Callable[..., World]
    declares: Callable[..., Any] | type | None = None
    internal: tuple[str, ...] = ("dtype", "generator")
    paths: tuple[str, ...] = ()

    @property
    def generated(self) -> bool:
        """Whether the builder draws its map from a random generator: the kind then has the
        key ``seed`` (:data:`MAP_SEED`)."""
        return "generator" in inspect.signature(self.build).parameters

    def keys(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """(annotations, defaults) of the kind's keys (``seed`` last for a generated map)."""
        keys, defaults = declared_keys(self.declares or self.build, internal=self.internal)
        if self.generated:  # the map's seed: map k is the builder's generator seed k
            keys[MAP_SEED] = int | None
            defaults[MAP_SEED] = None
        return keys, defaults

    def make(self, params: Mapping[str, Any], *, seed: int, dtype: torch.dtype) -> World:
        """The world of the (checked) keys ``params``; a generated map's generator seeded by
        ``params["seed"]``, or by ``seed`` (the run's) where that is null."""
        params = dict(params)
        if self.generated:
            map_seed = params.pop(MAP_SEED, None)
            params["generator"] = torch.Generator().manual_seed(
                seed if map_seed is None else map_seed
            )
        return self.build(**params, dtype=dtype)


@dataclass(frozen=True)
class GymnasiumWorldConfig:
    """The keys of a Gymnasium world (``kind: gymnasium``).

    Attributes:
        id: the Gymnasium id, e.g. ``FrozenLake-v1``, looked up in Gymnasium's registry; a
            ``module:Env`` id is refused unless the program has imported ``module`` already
            (a config does not import code)
        kwargs: keyword arguments of ``gymnasium.make``
        discount: γ
        horizon: H, or null
    """

    id: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    discount: float = 0.99
    horizon: int | None = None


def _registered_id(env_id: str) -> str:
    """A Gymnasium id to make from the registry as it stands. Gymnasium imports the module
    of a ``module:Env`` id before looking the environment up, which would let a config
    import (run) any installed module; such an id is refused unless the module is imported
    already (its environments registered by the program itself).

    Raises:
        FieldError: (``id``) a ``module:Env`` id whose module is not imported, naming it.
    """
    module, colon, _ = env_id.partition(":")
    if colon and module not in sys.modules:
        raise FieldError(
            "id",
            f"{short_repr(env_id)} would import the module {short_repr(module)} to "
            "register its environments, and a config does not import code; import it "
            "before building (its environments are then registered), or give a registered "
            "id such as 'FrozenLake-v1'",
        )
    return env_id


def _gymnasium_world(
    *,
    id: str,
    kwargs: Mapping[str, Any],
    discount: float,
    horizon: int | None,
    dtype: torch.dtype,
) -> World:
    """A tabular Gymnasium environment made from its registry (:func:`from_gymnasium`).

    Raises:
        FieldError: (``kind``) Gymnasium is not installed; (``id``) an id that would import
            a module, or one that cannot be made.
    """
    try:
        import gymnasium
    except ImportError:
        raise FieldError(
            "kind", "gymnasium worlds need the 'gymnasium' extra (pip install -e '.[gymnasium]')"
        ) from None
    env_id = _registered_id(id)
    try:
        env = gymnasium.make(env_id, **kwargs)
    except Exception as err:
        raise FieldError(
            "id", f"cannot make {short_repr(env_id)}: {short_text(str(err))}"
        ) from None
    return from_gymnasium(env, discount=discount, horizon=horizon, dtype=dtype)


@dataclass(frozen=True)
class FileWorldConfig:
    """The keys of a world read from a file (``kind: file``).

    Attributes:
        path: a world ``.npz`` ([format](worlds/file.md)), relative to the config file
    """

    path: str


def _file_world(*, path: str, dtype: torch.dtype) -> World:
    """A world ``.npz`` (:func:`load_world`).

    Raises:
        FieldError: (``path``) no such file.
    """
    try:
        return load_world(path, dtype=dtype)
    except FileNotFoundError as err:
        raise FieldError("path", str(err)) from None


#: World kinds by name, in the order the reference lists them.
WORLDS: dict[str, WorldKind] = {
    "gridworld": WorldKind(gridworld),
    "objectworld": WorldKind(objectworld, internal=("dtype", "generator", "objects")),
    "drone": WorldKind(drone_world),
    "random": WorldKind(random_mdp),
    "bus_engine": WorldKind(bus_engine),
    "gymnasium": WorldKind(_gymnasium_world, declares=GymnasiumWorldConfig),
    "file": WorldKind(_file_world, declares=FileWorldConfig, paths=("path",)),
}


def register_world(name: str, kind: WorldKind) -> None:
    """Make ``world: {kind: name, ...}`` build ``kind``.

    Raises:
        ValueError: ``name`` is not an identifier or is registered already.
    """
    add_kind(WORLDS, name, kind, what="world kind")
