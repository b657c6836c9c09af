"""Figures (extra ``plot``: matplotlib, PNG): arenas and trajectories over them.

``draw_scene`` draws one scene of an env (walls, static shapes, movers' paths and their t = 0
positions); ``plot_arenas`` draws the six arenas (a)-(f) side by side.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def draw_scene(ax, env, scene_id: int = 0, title: Optional[str] = None) -> None:
    """Draw scene ``scene_id`` of ``env`` (an ``envs.NavEnv``) on the matplotlib axes ``ax``."""
    import jax
    import jax.numpy as jnp
    from matplotlib.patches import Circle, Polygon, Rectangle

    from envs.scene import mover_positions

    scene = jax.tree_util.tree_map(lambda x: np.asarray(x[scene_id]), env.scenes)
    half = float(scene.half)
    ax.add_patch(Rectangle((-half, -half), 2 * half, 2 * half, fill=False, lw=2, color="k"))
    for (x, y, r), on in zip(scene.circles, scene.circle_active):
        if on:
            ax.add_patch(Circle((x, y), r, color="0.35"))
    for (x, y, hx, hy, c, s), on in zip(scene.boxes, scene.box_active):
        if on:
            corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
            rot = np.array([[c, -s], [s, c]])
            ax.add_patch(Polygon(corners @ rot.T + [x, y], color="0.35"))
    movers = jax.tree_util.tree_map(jnp.asarray, scene.movers)
    times = jnp.linspace(0.0, 200.0, 400)
    path = np.asarray(jax.vmap(lambda t: mover_positions(movers, jnp.zeros_like(movers.s0), t))(times))
    for m in np.nonzero(scene.movers.active)[0]:
        ax.plot(path[:, m, 0], path[:, m, 1], ":", color="tab:orange", lw=1)
        ax.add_patch(Circle(tuple(path[0, m]), float(scene.movers.radius[m]), color="tab:orange"))
    ax.set_xlim(-half - 0.1, half + 0.1)
    ax.set_ylim(-half - 0.1, half + 0.1)
    ax.set_aspect("equal")
    ax.axis("off")
    if title:
        ax.set_title(title, fontsize=10)


def plot_arenas(path: str | Path) -> Path:
    """The six arenas in one PNG at ``path``."""
    import envs

    plt = _pyplot()
    specs = envs.scenarios.load_specs()
    fig, axes = plt.subplots(1, len(envs.SCENARIOS), figsize=(3 * len(envs.SCENARIOS), 3.6))
    for ax, name in zip(axes, envs.SCENARIOS):
        draw_scene(ax, envs.make(name, episode_pairs=8), 0,
                   f"({name})\n{specs[name]['description'].split('(')[0].strip()}")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
