"""Write docs/configuration.md from the config dataclasses and the registries (worlds,
feature maps, reward models, trainers).

    python docs/scripts/make_config_reference.py

tests/test_docs.py checks that the page is up to date.
"""

from __future__ import annotations

import dataclasses
import inspect
import re
import textwrap
import typing
from pathlib import Path

from torch_irl import config as cfg
from torch_irl.envs.feature_registry import FEATURES
from torch_irl.envs.registry import MAP_SEED, WORLDS
from torch_irl.fieldtypes import REPR_LIMIT
from torch_irl.rewards.registry import REWARDS
from torch_irl.trainers.registry import TRAINERS

OUT = Path(__file__).resolve().parents[1] / "configuration.md"

HEADER = """# Configuration reference

A config is a YAML file of sections; every key is optional unless marked *required*, and
defaults fill what a config leaves out. The resolved config (every key) is saved as
`config.yaml` in the run directory. Unknown keys, wrong types and out-of-range values are
errors naming the file and the key path (`trainer.lr`); `--set key.path=value` overrides go
through the same checks. This page is generated from the code by
`docs/scripts/make_config_reference.py`.

```yaml
name: my_run          # default: the config file's stem
seed: 0
world: {kind: gridworld, layout: ["S..", "..G"]}
trainer: {name: maxent, lr: 0.1}
```
"""
#: The reader's bounds (torch_irl.config.parse_yaml), after the header.
LIMITS = textwrap.fill(
    "Configs and sweep files are read with YAML's safe loader, bounded: a document may hold "
    f"at most {cfg.MAX_YAML_NODES:,} nodes once its aliases are expanded (each alias counted "
    "at the size of what it repeats, so that a small file of nested anchors cannot make the "
    f"reader build billions of values) and nest at most {cfg.MAX_YAML_DEPTH} levels; a "
    "recursive alias is refused too. Error messages echo at most "
    f"{REPR_LIMIT} characters of a value. An alias is a copy of what it repeats: "
    "`--set a.k=2` changes `a` alone where `b: *x` repeats `a: &x {...}`.",
    width=92,
)


def _doc_items(doc: str | None, heading: str) -> dict[str, str]:
    """name → description from a Google-style docstring section (Args: or Attributes:)."""
    out: dict[str, str] = {}
    if not doc:
        return out
    lines = inspect.cleandoc(doc).splitlines()
    try:
        start = next(i for i, line in enumerate(lines) if line.strip() == f"{heading}:")
    except StopIteration:
        return out
    current: list[str] = []
    for line in lines[start + 1 :]:
        if line and not line.startswith(" "):
            break
        m = re.match(r"^    (\w[\w, ]*):\s*(.*)$", line)
        if m:
            current = [n.strip() for n in m.group(1).split(",")]
            for n in current:
                out[n] = m.group(2).strip()
        elif line.strip() and current:
            for n in current:
                out[n] += " " + line.strip()
    return out


def _type(annotation: object) -> str:
    text = str(annotation)
    text = re.sub(r"<class '([\w.]+)'>", r"\1", text)
    text = (
        text.replace("typing.", "")
        .replace("collections.abc.", "")
        .replace("torch.Tensor", "list of lists")
    )
    return text


def _fmt(value: object) -> str:
    if value is dataclasses.MISSING or value is inspect.Parameter.empty:
        return "*required*"
    return (
        f"`{value!r}`".replace("`None`", "`null`")
        .replace("`True`", "`true`")
        .replace("`False`", "`false`")
    )


def _cell(text: str) -> str:
    text = text.replace("``", "`").replace(":class:", "").replace(":func:", "")
    return text.replace("|", "\\|")


def _table(rows: list[tuple[str, str, str, str]]) -> str:
    body = "\n".join(f"| `{k}` | {_cell(t)} | {d} | {_cell(m)} |" for k, t, d, m in rows)
    return "| key | type | default | meaning |\n|---|---|---|---|\n" + body + "\n"


def _dataclass_rows(cls: type, skip: tuple[str, ...] = ()) -> list[tuple[str, str, str, str]]:
    hints = typing.get_type_hints(cls)
    docs = _doc_items(cls.__doc__, "Attributes")
    rows = []
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        default = (
            f.default
            if f.default is not dataclasses.MISSING
            else (
                f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
            )
        )
        rows.append((f.name, _type(hints[f.name]), _fmt(default), docs.get(f.name, "")))
    return rows


def _kinds_type(kinds: dict[str, object]) -> str:
    return _type(typing.Literal[tuple(kinds)])  # type: ignore[valid-type]


def _kinds_doc(kinds: dict[str, typing.Any]) -> str:
    return "; ".join(f"`{name}`: {k.doc}" if k.doc else f"`{name}`" for name, k in kinds.items())


def _world_parts() -> list[str]:
    parts = [
        "\n## `world`\n\n`kind` picks the world; the other keys are its builder's arguments.\n\n",
        _table([("kind", _kinds_type(WORLDS), "`'gridworld'`", "the world builder")]),
    ]
    for name, kind in WORLDS.items():
        keys, defaults = kind.keys()
        declares = kind.declares or kind.build
        if dataclasses.is_dataclass(declares):
            docs = _doc_items(declares.__doc__, "Attributes")
            heading = f"`kind: {name}`"
        else:
            docs = _doc_items(declares.__doc__, "Args")
            heading = f"`kind: {name}` (`torch_irl.envs.{declares.__name__}`)"
        docs[MAP_SEED] = (
            "the map's seed: the world is the builder's with `generator` seeded by it, so "
            "that map k is the same map wherever it is named (null: the run's `seed`)"
        )
        rows = [
            (k, _type(t), _fmt(defaults.get(k, inspect.Parameter.empty)), docs.get(k, ""))
            for k, t in keys.items()
        ]
        parts.append(f"\n### {heading}\n\n" + _table(rows))
    return parts


def _kind_section_parts(
    section: str, cls: type, selector: str, kinds: dict[str, typing.Any]
) -> list[str]:
    """A section that picks a kind: its shared keys, then each kind's own."""
    rows = []
    for row in _dataclass_rows(cls, skip=("configs",)):
        if row[0] == selector:
            row = (row[0], _kinds_type(kinds), row[2], f"{row[3]} {_kinds_doc(kinds)}.")
        rows.append(row)
    parts = [
        f"\n## `{section}`\n\n`{selector}` picks the kind; the keys of every kind's config "
        "are keys of the section too (read whatever the kind).\n\n",
        _table(rows),
    ]
    for name, kind in kinds.items():
        if kind.config is not None:
            parts.append(
                f"\n### `{selector}: {name}` (`{kind.config.__name__}`)\n\n"
                + _table(_dataclass_rows(kind.config))
            )
    return parts


def reference() -> str:
    parts = [HEADER, "\n", LIMITS, "\n\n## Top level\n\n"]
    top = [
        r
        for r in _dataclass_rows(cfg.ExperimentConfig)
        if r[0] in ("name", "seed", "device", "dtype")
    ]
    parts.append(_table(top))
    parts += _world_parts()
    for name, cls in cfg._SECTIONS.items():
        if name == "features":
            parts += _kind_section_parts(name, cls, "kind", FEATURES)
        elif name == "reward":
            parts += _kind_section_parts(name, cls, "model", REWARDS)
        else:
            parts.append(f"\n## `{name}`\n\n" + _table(_dataclass_rows(cls)))
        if cls is cfg.EvaluationConfig:
            parts.append(
                "\n### `evaluation.transfer` items\n\nEach changed world is a mapping "
                "([reward transfer](concepts/reward_transfer.md)):\n\n"
                + _table(_dataclass_rows(cfg.TransferWorldConfig))
            )
    parts.append(
        "\n## `trainer`\n\n`name` picks a registered trainer; the other keys are its "
        "config dataclass's fields.\n\n"
    )
    parts.append(_table([("name", "str", "`'maxent'`", f"one of {', '.join(TRAINERS)}")]))
    for name, entry in TRAINERS.items():
        parts.append(
            f"\n### `name: {name}` (`{entry.config.__name__}`)\n\n"
            + _table(_dataclass_rows(entry.config))
        )
    return "".join(parts)


def main() -> None:
    OUT.write_text(reference(), encoding="utf-8")


if __name__ == "__main__":
    main()
