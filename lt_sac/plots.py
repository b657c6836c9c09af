"""Figures (extra ``plot``: matplotlib, PNG): arenas, trajectories, training curves, UEM bars.

``draw_scene`` draws one scene of an env (walls, static shapes, movers' paths and their t = 0
positions); ``plot_arenas`` the six arenas (a)-(f); ``plot_trajectories`` robot paths over an
arena (Figure 8); ``plot_training_curves`` success and return with bands over seeds (Figures 5-7);
``plot_uem_bars`` UEM per scenario and algorithm (Figure 9).
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from envs import SCENARIOS, make
from envs.scenarios import load_specs
from envs.scene import mover_positions
from lt_sac.runfolder import read_config, read_metrics, training_curve
from lt_sac.scoring import smoothed_success


def _pyplot():
    # Lazy: matplotlib is the optional extra `plot`; importing this module must not need it.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy, as above; after choosing the headless backend

    return plt


def draw_scene(ax, env, scene_id: int = 0, title: Optional[str] = None) -> None:
    """Draw scene ``scene_id`` of ``env`` (an ``envs.NavEnv``) on the matplotlib axes ``ax``."""
    from matplotlib.patches import Circle, Polygon, Rectangle  # lazy: the `plot` extra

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
    plt = _pyplot()
    specs = load_specs()
    fig, axes = plt.subplots(1, len(SCENARIOS), figsize=(3 * len(SCENARIOS), 3.6))
    for ax, name in zip(axes, SCENARIOS):
        draw_scene(ax, make(name, episode_pairs=8), 0,
                   f"({name})\n{specs[name]['description'].split('(')[0].strip()}")
    fig.tight_layout()
    return _save(fig, path)


def plot_training_curves(run_dirs, path: str | Path, window: int = 100) -> Path:
    """Training success rate and mean return against finished episodes, one line per folder:
    the mean over its runs (seeds) with a band from the lowest to the highest run (Figures 5-7)."""
    plt = _pyplot()
    fig, (ax_s, ax_r) = plt.subplots(1, 2, figsize=(10, 3.6))
    for run_dir in run_dirs:
        lines = read_metrics(run_dir)
        if not lines:  # nothing trained (zero-shot)
            continue
        n_runs = len(np.atleast_1d(lines[0]["episodes"])) if lines else 0
        curves = [training_curve(lines, i) for i in range(n_runs)]
        if not curves:
            continue
        x = np.cumsum(curves[0][0])
        succ = np.array([smoothed_success(e, s, window) for e, s, _ in curves])
        ret = np.array([r / np.maximum(e, 1) for e, _, r in curves])
        config = read_config(run_dir).config
        label = f"{config.algo} ({config.scenario})"
        for ax, y in ((ax_s, succ), (ax_r, ret)):
            line, = ax.plot(x, y.mean(0), label=label)
            ax.fill_between(x, y.min(0), y.max(0), alpha=0.2, color=line.get_color())
    ax_s.set_ylabel("training success rate")
    ax_r.set_ylabel("mean episode return")
    for ax in (ax_s, ax_r):
        ax.set_xlabel("finished training episodes (all envs)")
        ax.grid(alpha=0.3)
    ax_s.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def plot_uem_bars(rows, path: str | Path) -> Path:
    """UEM per scenario and algorithm (Figure 9) from ``lt_sac.evaluation.table_rows``, with error
    bars where rows carry ``UEM_ci95`` (a half-width)."""
    plt = _pyplot()
    scenarios = sorted({r["scenario"] for r in rows})
    algos = sorted({r["algo"] for r in rows})
    width = 0.8 / max(len(algos), 1)
    fig, ax = plt.subplots(figsize=(max(4, 1.5 * len(scenarios)), 3.6))
    for j, algo in enumerate(algos):
        pick = lambda s, key: next((r.get(key, np.nan) for r in rows
                                    if r["scenario"] == s and r["algo"] == algo), np.nan)
        ax.bar(np.arange(len(scenarios)) + j * width, [pick(s, "UEM") for s in scenarios], width,
               yerr=[pick(s, "UEM_ci95") for s in scenarios], capsize=2, label=algo)
    ax.set_xticks(np.arange(len(scenarios)) + 0.4 - width / 2, [f"({s})" for s in scenarios])
    ax.set_ylabel("UEM")
    ax.legend(fontsize=8, ncol=len(algos), loc="upper center", bbox_to_anchor=(0.5, -0.1))
    fig.tight_layout()
    return _save(fig, path)


def plot_trajectories(env, poses, path: str | Path, goals=None, title: Optional[str] = None) -> Path:
    """Robot paths ``poses`` (list of (T, >=2) arrays, m) over scene 0 of ``env`` (Figure 8)."""
    return plot_trajectory_grid([(env, poses, goals, title)], path, columns=1)


def plot_trajectory_grid(panels, path: str | Path, columns: int) -> Path:
    """One panel per ``(env, poses, goals, title)`` of ``panels``, ``columns`` to a row: the paths
    ``poses`` (list of (T, >=2) arrays, m) over scene 0 of ``env``, starts as dots, ``goals``
    (list of (2,) or None) as stars."""
    plt = _pyplot()
    rows = -(-len(panels) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(4 * columns, 4 * rows), squeeze=False)
    for ax in axes.reshape(-1)[len(panels):]:
        ax.set_axis_off()
    for ax, (env, poses, goals, title) in zip(axes.reshape(-1), panels):
        draw_scene(ax, env, 0, title)
        for i, p in enumerate(poses):
            p = np.asarray(p)
            ax.plot(p[:, 0], p[:, 1], lw=1.5)
            ax.plot(p[0, 0], p[0, 1], "o", color="tab:green", ms=4)
            if goals is not None:
                ax.plot(goals[i][0], goals[i][1], "*", color="tab:red", ms=9)
    fig.tight_layout()
    return _save(fig, path)


def _save(fig, path) -> Path:
    plt = _pyplot()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
