"""Pictures of grid worlds: per-cell values as a heatmap, the policy as arrows, trajectories.

``render_world`` returns an (H, W, 3) uint8 RGB array, which TensorBoard's ``add_image``
(with ``dataformats="HWC"``) and any image writer take; ``ascii_world`` is the terminal view.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch

from torch_irl.data.demonstrations import Demonstrations
from torch_irl.envs.world import World

if TYPE_CHECKING:
    from matplotlib.patches import Rectangle

__all__ = ["ascii_world", "render_world"]

# Map characters drawn as coloured cells, per world (RGB in [0, 1]).
_MARKS = {
    "gridworld": {"#": ("wall", (0.15, 0.15, 0.15)), "G": ("goal", (1.0, 0.84, 0.0))},
    "drone": {
        "T": ("tree", (0.13, 0.55, 0.13)),
        "S": ("shooter", (0.0, 0.8, 0.8)),
        "P": ("pick-up", (1.0, 0.9, 0.1)),
        "D": ("drop-off", (0.1, 0.3, 1.0)),
        "B": ("base", (0.9, 0.1, 0.1)),
    },
}
_ARROWS = {"north": "↑", "south": "↓", "east": "→", "west": "←", "stay": "·", "hover": "·"}
_DELTA = {"north": (-1, 0), "south": (1, 0), "east": (0, 1), "west": (0, -1)}


def _grid(world: World) -> tuple[torch.Tensor, list[str]]:
    if world.coords is None or world.layout is None:
        raise ValueError(f"world {world.name!r} has no grid (coords and layout) to draw")
    return world.coords, world.layout


def _layer(world: World, carrying: int) -> torch.Tensor:
    """Indices of the states drawn: all, or those with the given carrying flag."""
    coords, _ = _grid(world)
    if coords.shape[1] == 3:
        return (coords[:, 2] == carrying).nonzero().squeeze(1)
    return torch.arange(coords.shape[0])


def _actions(world: World, policy: torch.Tensor) -> torch.Tensor:
    p = policy.detach().cpu()
    p = p[0] if p.ndim == 3 else p
    if p.shape[0] != world.mdp.n_states:
        raise ValueError(f"policy has {p.shape[0]} rows, the world {world.mdp.n_states} states")
    return p.argmax(-1)


def render_world(
    world: World,
    *,
    values: torch.Tensor | None = None,
    policy: torch.Tensor | None = None,
    trajectories: Demonstrations | None = None,
    carrying: int = 0,
    title: str | None = None,
    cell_pixels: int = 24,
) -> np.ndarray:
    """Draw a grid world.

    Args:
        world: a world with ``coords`` and ``layout``.
        values: optional (S,) per-state values (reward, value, visitation) as a heatmap.
        policy: optional (S, A) or (H, S, A) policy; its most likely action (at t = 0) as
            arrows.
        trajectories: optional demonstrations, drawn as lines (at most 20).
        carrying: for the drone world, which layer (0 or 1) of (row, col, carrying) to draw.
        title: optional title.
        cell_pixels: size of one cell.

    Returns:
        (H, W, 3) uint8 RGB image.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    coords, layout = _grid(world)
    n_rows, n_cols = len(layout), len(layout[0])
    show = _layer(world, carrying)
    dpi = 100
    cell_pixels = max(cell_pixels, 360 // n_cols)  # small maps still get a readable picture
    fig = Figure(
        figsize=(n_cols * cell_pixels / dpi + 1.2, n_rows * cell_pixels / dpi + 0.6), dpi=dpi
    )
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.02, 0.07, 0.8, 0.84))
    image = np.full((n_rows, n_cols), np.nan)
    if values is not None:
        v = values.detach().cpu().to(torch.float64)
        if tuple(v.shape) != (world.mdp.n_states,):
            raise ValueError(
                f"values must have shape ({world.mdp.n_states},), got {tuple(v.shape)}"
            )
        rc = coords[show]
        image[rc[:, 0].numpy(), rc[:, 1].numpy()] = v[show].numpy()
        mesh = ax.imshow(image, cmap="viridis", interpolation="nearest")
        fig.colorbar(mesh, ax=ax, fraction=0.046, pad=0.02)
    else:
        ax.imshow(np.zeros((n_rows, n_cols)), cmap="Greys", vmin=0, vmax=1)
    marks = _MARKS.get(world.name, {})
    for r, row in enumerate(layout):
        for c, ch in enumerate(row):
            if ch in marks:
                ax.add_patch(_square(r, c, marks[ch][1]))
    present = [
        (name, colour) for ch, (name, colour) in marks.items() if any(ch in row for row in layout)
    ]
    if present:
        from matplotlib.patches import Patch

        handles = [Patch(color=colour, label=name) for name, colour in present]
        ax.legend(
            handles=handles,
            loc="upper left",
            bbox_to_anchor=(0.0, -0.01),
            ncol=len(handles),
            fontsize=7,
            frameon=False,
            handlelength=1.0,
        )
    objects = world.info.get("objects")
    if isinstance(objects, torch.Tensor):  # objectworld: outer colour ring, inner colour dot
        palette = ("red", "blue", "orange", "magenta", "cyan", "lime")
        rows, cols, outer, inner = objects.to(torch.int64).T.tolist()
        # (zorder 2, a line's: drawn over the policy's arrows)
        ax.scatter(cols, rows, s=11**2, c=[palette[o % len(palette)] for o in outer], zorder=2)
        ax.scatter(
            cols,
            rows,
            s=5**2,
            c=[palette[i % len(palette)] for i in inner],
            edgecolors="white",
            linewidths=1.0,
            zorder=2,
        )
    if policy is not None:
        # All arrows as one quiver and all dots as one line of markers: one artist each,
        # not one per state (a patch each took about 1 ms to draw: 1 s for a 32 × 32 map).
        actions = _actions(world, policy)
        ink = "white" if values is not None else "black"  # visible on the heatmap or on white
        arrows, dots = [], []
        for s in show.tolist():
            name = world.action_names[int(actions[s])] if world.action_names else ""
            r, c = int(coords[s, 0]), int(coords[s, 1])
            if name in _DELTA:
                arrows.append((r, c, *_DELTA[name]))
            else:
                dots.append((r, c))
        if arrows:
            # From 0.25 behind the cell's centre, 0.4 long (head 0.15 long, 0.2 wide), in
            # data units, so that the arrows follow the inverted row axis.
            r, c, dr, dc = np.array(arrows, dtype=np.float64).T
            ax.quiver(
                c - 0.25 * dc,
                r - 0.25 * dr,
                0.4 * dc,
                0.4 * dr,
                angles="xy",
                scale_units="xy",
                scale=1.0,
                units="xy",
                width=0.05,
                headwidth=4.0,
                headlength=3.0,
                headaxislength=3.0,
                color=ink,
            )
        if dots:
            r, c = np.array(dots, dtype=np.float64).T
            ax.plot(c, r, "o", color=ink, markersize=3, linestyle="none")
    if trajectories is not None:
        for i in range(min(trajectories.n_trajectories, 20)):
            path = trajectories.states[i, : int(trajectories.lengths[i]) + 1]
            xy = coords[path].numpy()
            ax.plot(xy[:, 1], xy[:, 0], "-", color="orangered", alpha=0.6, linewidth=1.5)
            ax.plot(xy[0, 1], xy[0, 0], "o", color="orangered", markersize=4)
    ax.set_xlim(-0.5, n_cols - 0.5)
    ax.set_ylim(n_rows - 0.5, -0.5)
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=9)
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    return np.ascontiguousarray(rgba[..., :3])


def _square(r: int, c: int, colour: tuple[float, float, float]) -> Rectangle:
    from matplotlib.patches import Rectangle

    return Rectangle((c - 0.5, r - 0.5), 1, 1, facecolor=colour, edgecolor="black", linewidth=0.8)


def ascii_world(world: World, *, policy: torch.Tensor | None = None, carrying: int = 0) -> str:
    """The map as text, with the policy's most likely action drawn on free cells.

    Args:
        world: a world with ``coords`` and ``layout``.
        policy: optional (S, A) or (H, S, A) policy.
        carrying: the drone world's layer to draw.
    """
    coords, layout = _grid(world)
    grid = [list(row) for row in layout]
    if policy is not None:
        actions = _actions(world, policy)
        for s in _layer(world, carrying).tolist():
            r, c = int(coords[s, 0]), int(coords[s, 1])
            if grid[r][c] == ".":
                name = world.action_names[int(actions[s])]
                grid[r][c] = _ARROWS.get(name, "?")
    return "\n".join("".join(row) for row in grid)
