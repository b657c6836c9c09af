"""One policy for unseen arenas and a real sensor (issue 14): SAC with the ``recipe`` preset trained
on procedural pools (``envs.worlds``), with and without a learnability curriculum
(``lt_sac.curriculum``) and per-episode domain randomisation (``envs.fidelity``), then tested
without further training (``lt_sac.pool_evaluation``):

- on a held-out pool of every family (``layout_seed`` 1000, never a training seed, at difficulty
  0.5 whatever the cell trained on; the arenas (a)-(f) are in no training pool), randomisation
  off and on: success and CVaR-10% over layouts;
- zero-shot on each of (a)-(f), randomisation off and on;
- which imperfection costs most: the policies on (c) and (f) with each option of the
  randomisation alone, at the top of its range.

Training setups (5 seeds vmapped per cell, ``STEPS`` env steps each unless said):

- ``open``: the original ``random`` layouts (circles, boxes, movers), uniform sampling;
- ``mixed``: every family (open, walls, rooms, deadends, movers), uniform;
- ``mixed, curriculum``: the same, layouts sampled by learnability;
- ``mixed, DR``: every family, uniform, randomisation on in training;
- ``mixed, DR, curriculum``: both;
- ``mixed, DR, last action``: randomisation on, the last commanded action in the observation
  (``action_history = 1``: with a step of latency, the command not yet executed);
- ``walls only``: the family that fails in the mixed pool, alone (is it learnable at all?);
- the last one with the budget of the issue's target, about 10 minutes of one training command:
  1 M env steps with the learning rate decayed to 10% (``LONG``), or 128 x 2 networks for
  450 k steps (``LONG_WIDE``);
- the geodesic potential (``reward='geodesic'``, ``envs.geodesic``: progress and heading measured
  along the shortest path on the free space, so the detour to a wall's gap is progress): walls
  only, mixed, and mixed with DR and the last action; it draws each layout's goals from 32 goal
  points, so ``walls only, 32 goals per layout`` (the potential reward with those goals) is its
  control; its tests draw their goals as every other cell's do (``UNSHAPED``);
- on top of the best of those (mixed, DR, last action, geodesic), the inputs: 90 beams instead of
  41, the last 8 commanded actions, 3 stacked scans; and 200 training layouts instead of 40 (16
  goal points each, for the fields' memory), with the potential reward as its control;
- privileged critics (``envs.privileged``, an asymmetric actor-critic: the critics see features
  the policy does not, the policy and what is exported stay as they were), with the geodesic
  potential: on mixed, DR, last action, the path (the geodesic distance and direction) and this
  episode's drawn fidelity, each alone and both; on mixed without DR, the path, also for 500 k
  steps and for 1 M steps with the learning rate decayed to 10% (``LONG``); on walls only, the
  path, and with DR and the last action, the path and the fidelity;
- wheel coupling at full strength in every training episode (the Burger's wheel-speed limit,
  drawn as ``randomize`` (coupling, 1, 1), so that each test's own randomisation replaces it), on
  mixed with the path critics, 500 k steps: at full strength in the tests, coupling alone turned
  the 500 k policy's (c) success from 0.92 to 0.51, mostly timeouts (it turns while it drives, and
  coupling then takes its speed);
- the proximity penalty that lifted (c) in ``experiments.recipe`` (``experiments.common.PROXIMITY``:
  -0.2 per step at contact with any obstacle, 0 from 0.3 m of clearance on) on the same 500 k
  cell; its tests keep it (a reward term changes no success);
- the randomisation of the tests in training for 500 k steps, with the last action in the input,
  the critics seeing the path and the drawn fidelity, and the proximity penalty; the same with
  collision -30 (the price that lifted (f) in ``experiments.recipe``), that with 128 x 2
  networks for 300 k steps (about the same wall-clock), and that with each training layout's
  difficulty drawn from [0.5, 1] (``HARDER``: the movers of (e) and (f) in number and speed),
  and that with the last 2 scans in the policy's input (where the movers go); and, as a
  diagnostic of (f), that cell's learner on the ``movers`` family alone at difficulty 1 (six
  movers, up to 0.22 m/s, no walls: does a pool of (f)-like layouts teach (f)?), and the mixed
  pool with only its movers family at difficulty 1 (``family_difficulty``), and with three of
  every seven layouts of that family (``MOVERS_3X``), for 500 k and for 700 k steps (the
  target's 10 minutes), the latter also with the learnability curriculum, and with four of every
  eight (``MOVERS_4X``) for 700 k steps;
- on the 3-in-7, 700 k cell, what wheel coupling (the imperfection that costs (f) most) needs:
  wheel-limited actions (``wheel_limited_actions``, ``envs.robot``: no action asks for a speed the
  wheel limit takes away, so coupling of any strength changes nothing), or the last 2 commanded
  actions in the input (with a step of latency, the command behind the last executed motion:
  coupling's strength can be read from the two), that also with the learnability curriculum, and
  both for 850 k steps in about the same wall-clock (``LEANER_LOOP``: fewer checkpoints and
  evaluations), and the 700 k cell again with seeds 5-9 (a replicate);
- what (f)'s movers need beyond that cell: its critics seeing the movers' positions and velocities
  too (``privileged`` movers); a penalty near movers with a wider margin (``MOVER_PROXIMITY``);
  128 x 2 and 96 x 2 networks for the same 700 k steps (is it capacity?), 96 x 2 for 600 k
  (within the 10 minutes?); and the movers-only learner with the last 2 actions as a source (its
  run 0) whose policy the 3-in-7 learner fuses with its own (``t-sac``, FPTM): the paper's
  transfer, from a specialist in movers to the generalist. (``ft-sac`` from it is refused: its
  critics would be the source's, and the critics' privileged inputs need critics of their own.)
- beyond those: the learnability curriculum on the 96 x 2, 700 k cell; and the 96 x 2, 600 k
  cell distilled from the same movers-only policy (``distill``, ``lt_sac.sac``: the generalist's
  own actor acts alone, its mode pulled towards the specialist's action wherever its critics value
  that action higher, with weight 0.2 and 1.0; and with weight 0.5, 1.0 and 2.0 on the layouts
  with movers only, ``distill_where='movers'``, the weight 1.0 one also for 700 k steps), so that
  one plain network carries both skills;
- within the target's 10 minutes, source and student in one command: a 250 k source and a 450 k
  student; and with the CPU split into a device per seed (``cpu_devices=5``), the 500 k source
  and the 600 k student again, a 250 k source with a 600 k student, and the 128 x 2, 700 k cell;
- the student's terms, on five devices from the 500 k source: a 64 x 2 student (the source's
  width) for 500 k steps, new or starting as the source's networks (``distill_init``); the
  96 x 2, 600 k student cloning the source without the critics' filter (``distill_filter``)
  at weight 1.0 and 0.3, and at 1.0 only within 1 m or 0.5 m of a mover (``distill_within``; the
  0.5 m one also with seeds 5-9, and for 450 k and 500 k steps: source and student within the
  10 minutes?); and the filtered student with the teacher acting in 4 of the 16 envs on the movers
  layouts (``teacher_envs``);
- the 0.5 m clone of the 250 k source (source and student within the 10 minutes?), also with
  seeds 5-9; and for the walls, the family that fails held-out: the 0.5 m clone with the walls
  family twice in the pool (``WALLS_2X``), only where every wall and static shape is beyond 0.5 m
  as well (``distill_statics_beyond``: what is near is then the mover, so the specialist's answer
  to it is not taught for a wall's gap), at weight 0.5 (also with seeds 5-9) and 0.7, and within
  0.3 m of a mover; and the 0.5 m clone on one device (the five-device cells' walls were lower:
  is it the devices?); and a memory of the episode's progress in the student's input
  (``progress_memory``, ``PROGRESS`` steps: the steps since the distance to the goal last fell
  to a new low, and how far it is above that low; the source sees none of it) for the walls'
  timeouts, on the 0.5 m clones at weight 1.0 and 0.5 and on the 500 k clone (source and
  student within the 10 minutes?), with seeds 5-9 as replicates, and on the 500 k clone with a
  horizon of twice ``PROGRESS``;
- on the 500 k clone with the progress memory, for the walls' timeouts (searches along a wall
  that turn back before its gap, seen in the held-out walls layouts' trajectories): a memory of
  where the robot has been (``trail_memory``, ``TRAIL`` steps: the average of its past
  positions, seen from the robot; also with three times the horizon), and each sparse beam's
  widest opening in the full 360-beam scan (``openings``: gaps that fall between the sparse
  beams), each with seeds 5-9 as a replicate.

Inputs: the observation always carries the previous executed (v, w).

    python -m experiments.generalist [--quick]
    python -m experiments.generalist --only NAME,...   # those cells; the tables' other rows kept
"""
from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from envs.scenarios import NAMES as ARENAS
from envs.worlds import NAMES as FAMILIES
from experiments.common import PAPER_REWARD, PROXIMITY, QUICK, Budget, Cell, add_only, \
    check_only, parser, replace_rows, setup, train_cells, write_table, write_timing
from lt_sac.checkpoint import write_atomic
from lt_sac.pool_evaluation import evaluate_pool
from lt_sac.runfolder import SUMMARY, read_config
from lt_sac.scoring import mean_ci95
from lt_sac.sweep import Sweep, enable_cache

STEPS = 250_000
LAYOUTS = 40
HELD_OUT_SEED = 1000
HELD_OUT_DIFFICULTY = 0.5
"""The held-out pool's difficulty (``EnvConfig``'s default), every family's, whatever a cell
trained on."""
MIXED = ",".join(FAMILIES)
MOVERS_3X = MIXED + ",movers,movers"
"""Every family, with three movers layouts in every seven (layouts cycle through the list)."""
MOVERS_4X = MOVERS_3X + ",movers"
"""Every family, with four movers layouts in every eight."""
WALLS_2X = MOVERS_3X + ",walls"
"""``MOVERS_3X`` with a second walls layout in every eight (48 layouts: 12 walls, 18 movers, 6 of
each other family)."""
RANDOMIZE = (("lidar_noise", 0.0, 0.02), ("dropout", 0.0, 0.05), ("latency", 0, 1),
             ("motor_noise", 0.0, 0.1), ("coupling", 0.0, 1.0))
"""The randomisation of the issue's target: LiDAR noise up to 0.02 m, up to 5% dropouts, up to
one step of latency, motor noise up to 10%, wheel coupling of any strength."""
ALONE = tuple((name, ((name, hi, hi),)) for name, _, hi in RANDOMIZE)
"""Each imperfection alone at the top of its range, for the sensitivity table."""

HARDER = (0.5, 1.0)
"""A training pool whose layouts each draw their difficulty from [0.5, 1]: up to (f)'s six movers
at up to 0.22 m/s, and gaps down to (c)'s; the held-out pool stays at 0.5."""

LONG = (("total_steps", 1_000_000), ("lr_end", 0.1))
"""The one training command of the issue's target (about 10 minutes on 2 cores): 4x the steps,
the learning rate decayed linearly to 10%."""
LONG_WIDE = (("total_steps", 450_000), ("lr_end", 0.1), ("hidden", (128, 128)))
"""The same wall-clock spent on wider networks and fewer steps."""

PROGRESS = 50
"""The progress memory's horizon (``progress_memory``, ``envs.observation``): 50 control steps,
10 s at dt = 0.2 s, a tenth of an episode's limit."""

TRAIL = 50
"""The trail memory's horizon (``trail_memory``, ``envs.observation``): 50 control steps, so that
driving straight at full speed the trail point lags 2.2 m behind the robot."""

LEANER_LOOP = (("checkpoint_every", 10), ("eval_every", 10))
"""A checkpoint and an evaluation every 10 chunks instead of every 1 and 2: what they cost the
700 k cells (a 244 MB checkpoint of 5 seeds' replay buffers, 0.87 s to write, and 100 trials per
seed) went to training steps instead; neither changes what is learned."""

MOVER_PROXIMITY = (("mover_proximity_reward", -0.5), ("mover_proximity_margin", 0.5))
"""A wider berth for what moves (``envs.reward``): -0.5 per step at contact with a mover, 0 from
0.5 m of clearance on (the static proximity penalty: -0.2, 0.3 m)."""

FULL = Budget(seeds=5, steps=STEPS, pretrain_episodes=1, pretrain_steps=1, trials=100,
              scenarios=ARENAS, preset="recipe", env=(("random_layouts", LAYOUTS),),
              path_test=False)
QUICK_BUDGET = dataclasses.replace(QUICK, preset="recipe")


def replaced(options: tuple, new: tuple) -> tuple:
    """``options`` ((name, value), ...) with those named in ``new`` dropped, then ``new``."""
    return tuple(o for o in options if o[0] not in dict(new)) + new


def seeds_5_9(c: Cell) -> Cell:
    """Cell ``c`` with seeds 5-9 instead of 0-4 (a replicate)."""
    return dataclasses.replace(c, name=f"{c.name}-seeds-5-9", label=f"{c.label}, seeds 5-9",
                               config=replaced(c.config, (("seed", 5),)))


def cells(quick: bool = False) -> list[Cell]:
    """The training setups (the quick budget's: one, with DR and the last action)."""
    dr = (("randomize", RANDOMIZE),)
    learn = (("curriculum", "learnability"),)
    mixed = (("worlds", MIXED),)
    actions = (("action_history", 1),)
    geo = (("reward", "geodesic"),)
    walls = (("worlds", "walls"),)
    many = (("random_layouts", 200),)
    goals = (("goals_per_scene", 32),)  # the geodesic reward's goals, with the potential reward
    coupled = (("randomize", (("coupling", 1.0, 1.0),)),)  # the Burger's wheel limit, every episode
    # the DR cell of session 13 but for its worlds: the test's randomisation, the last action, the
    # geodesic potential, critics seeing the path and the fidelity, proximity, collision -30
    careful = dr + actions + geo + (("privileged", ("geodesic", "fidelity")),) + PROXIMITY + (
        ("collision_reward", -30.0),)
    careful_label = ("DR, last action, geodesic, critics see path + fidelity, proximity penalty, "
                     "collision -30")
    half_m = (("total_steps", 2 * STEPS),)
    hard_movers = (("family_difficulty", (("movers", 1.0),)),)
    grid = [Cell("generalist-open", "random", "sac", env=(("worlds", "open"),), label="open"),
            Cell("generalist-mixed", "random", "sac", env=mixed, label="mixed"),
            Cell("generalist-mixed-curriculum", "random", "sac", env=mixed, config=learn,
                 label="mixed, curriculum"),
            Cell("generalist-mixed-dr", "random", "sac", env=mixed + dr, label="mixed, DR"),
            Cell("generalist-mixed-dr-curriculum", "random", "sac", env=mixed + dr, config=learn,
                 label="mixed, DR, curriculum"),
            Cell("generalist-mixed-dr-actions", "random", "sac", env=mixed + dr + actions,
                 label="mixed, DR, last action"),
            Cell("generalist-walls", "random", "sac", env=walls, label="walls only"),
            Cell("generalist-long", "random", "sac", env=mixed + dr + actions, config=LONG,
                 label="mixed, DR, last action, 1 M steps, lr decay"),
            Cell("generalist-long-wide", "random", "sac", env=mixed + dr + actions,
                 config=LONG_WIDE, label="mixed, DR, last action, 128 x 2, 450 k steps, lr decay"),
            Cell("generalist-walls-goals", "random", "sac", env=walls + goals,
                 label="walls only, 32 goals per layout"),
            Cell("generalist-walls-geodesic", "random", "sac", env=walls + geo,
                 label="walls only, geodesic"),
            Cell("generalist-mixed-geodesic", "random", "sac", env=mixed + geo,
                 label="mixed, geodesic"),
            Cell("generalist-mixed-dr-actions-geodesic", "random", "sac",
                 env=mixed + dr + actions + geo, label="mixed, DR, last action, geodesic"),
            Cell("generalist-geodesic-beams90", "random", "sac",
                 env=mixed + dr + actions + geo + (("obs_beams", 90),),
                 label="mixed, DR, last action, geodesic, 90 beams"),
            Cell("generalist-geodesic-actions8", "random", "sac",
                 env=mixed + dr + geo + (("action_history", 8),),
                 label="mixed, DR, last 8 actions, geodesic"),
            Cell("generalist-geodesic-history3", "random", "sac",
                 env=mixed + dr + actions + geo + (("history", 3),),
                 label="mixed, DR, last action, geodesic, 3 scans"),
            Cell("generalist-mixed-dr-actions-200", "random", "sac",
                 env=mixed + dr + actions + many, label="mixed, DR, last action, 200 layouts"),
            Cell("generalist-geodesic-200", "random", "sac", env=mixed + dr + actions + geo + many
                 + (("goals_per_scene", 16),),
                 label="mixed, DR, last action, geodesic, 200 layouts (16 goals each)"),
            Cell("generalist-critic-path-fidelity", "random", "sac",
                 env=mixed + dr + actions + geo + (("privileged", ("geodesic", "fidelity")),),
                 label="mixed, DR, last action, geodesic, critics see path + fidelity"),
            Cell("generalist-critic-fidelity", "random", "sac",
                 env=mixed + dr + actions + geo + (("privileged", ("fidelity",)),),
                 label="mixed, DR, last action, geodesic, critics see fidelity"),
            Cell("generalist-walls-critic-path", "random", "sac",
                 env=walls + geo + (("privileged", ("geodesic",)),),
                 label="walls only, geodesic, critics see path"),
            Cell("generalist-critic-path", "random", "sac",
                 env=mixed + dr + actions + geo + (("privileged", ("geodesic",)),),
                 label="mixed, DR, last action, geodesic, critics see path"),
            Cell("generalist-mixed-critic-path", "random", "sac",
                 env=mixed + geo + (("privileged", ("geodesic",)),),
                 label="mixed, geodesic, critics see path"),
            Cell("generalist-walls-dr-critic-path-fidelity", "random", "sac",
                 env=walls + dr + actions + geo + (("privileged", ("geodesic", "fidelity")),),
                 label="walls only, DR, last action, geodesic, critics see path + fidelity"),
            Cell("generalist-mixed-critic-path-500k", "random", "sac",
                 env=mixed + geo + (("privileged", ("geodesic",)),),
                 config=(("total_steps", 2 * STEPS),),
                 label="mixed, geodesic, critics see path, 500 k steps"),
            Cell("generalist-mixed-critic-path-long", "random", "sac",
                 env=mixed + geo + (("privileged", ("geodesic",)),), config=LONG,
                 label="mixed, geodesic, critics see path, 1 M steps, lr decay"),
            Cell("generalist-mixed-critic-path-coupled-500k", "random", "sac",
                 env=mixed + geo + (("privileged", ("geodesic",)),) + coupled,
                 config=(("total_steps", 2 * STEPS),),
                 label="mixed, geodesic, critics see path, wheel coupling, 500 k steps"),
            Cell("generalist-mixed-critic-path-proximity-500k", "random", "sac",
                 env=mixed + geo + (("privileged", ("geodesic",)),) + PROXIMITY,
                 config=(("total_steps", 2 * STEPS),),
                 label="mixed, geodesic, critics see path, proximity penalty, 500 k steps"),
            Cell("generalist-dr-critic-path-fidelity-proximity-500k", "random", "sac",
                 env=mixed + dr + actions + geo + (("privileged", ("geodesic", "fidelity")),)
                 + PROXIMITY, config=(("total_steps", 2 * STEPS),),
                 label="mixed, DR, last action, geodesic, critics see path + fidelity, proximity "
                       "penalty, 500 k steps"),
            Cell("generalist-dr-critic-path-fidelity-proximity-collision-30-500k", "random", "sac",
                 env=mixed + careful, config=half_m, label=f"mixed, {careful_label}, 500 k steps"),
            Cell("generalist-dr-critic-path-fidelity-proximity-collision-30-wide-300k", "random",
                 "sac", env=mixed + careful,
                 config=(("total_steps", 300_000), ("hidden", (128, 128))),
                 label=f"mixed, {careful_label}, 128 x 2, 300 k steps"),
            Cell("generalist-dr-critic-path-fidelity-proximity-collision-30-hard-500k", "random",
                 "sac", env=mixed + careful + (("difficulty", HARDER),), config=half_m,
                 label=f"mixed, {careful_label}, difficulty 0.5-1 per layout, 500 k steps"),
            Cell("generalist-dr-critic-path-fidelity-proximity-collision-30-history2-500k",
                 "random", "sac", env=mixed + careful + (("history", 2),), config=half_m,
                 label=f"mixed, {careful_label}, the last 2 scans, 500 k steps"),
            Cell("generalist-movers-hard-dr-critic-path-fidelity-proximity-collision-30-500k",
                 "random", "sac", env=(("worlds", "movers"), ("difficulty", 1.0)) + careful,
                 config=half_m, label=f"movers only at difficulty 1, {careful_label}, 500 k steps"),
            Cell("generalist-dr-critic-path-fidelity-proximity-collision-30-movers-hard-500k",
                 "random", "sac", env=mixed + careful + hard_movers, config=half_m,
                 label=f"mixed, the movers at difficulty 1, {careful_label}, 500 k steps")]
    movers_mixes = (("3x", MOVERS_3X, "3 of 7", 500, ()), ("3x", MOVERS_3X, "3 of 7", 700, ()),
                    ("3x", MOVERS_3X, "3 of 7", 700, learn), ("4x", MOVERS_4X, "4 of 8", 700, ()))
    grid += [Cell(f"generalist-dr-critic-path-fidelity-proximity-collision-30-movers-{tag}-hard-"
                  f"{k}k" + ("-curriculum" if curriculum else ""), "random", "sac",
                  env=(("worlds", worlds),) + careful + hard_movers,
                  config=(("total_steps", k * 1000),) + curriculum,
                  label=f"mixed, {share} layouts movers at difficulty 1, {careful_label}, "
                        f"{k} k steps" + (", curriculum" if curriculum else ""))
             for tag, worlds, share, k, curriculum in movers_mixes]
    best = grid[-3]  # 3 of 7 movers layouts, 700 k steps, uniform
    actions2 = (("action_history", 2),)
    longer = LEANER_LOOP + (("total_steps", 850_000),)
    hidden96 = (("hidden", (96, 96)),)
    grid += [dataclasses.replace(
        best, name=best.name.replace("700k", steps) + f"-{tag}",
        label=best.label.replace("700 k", steps.replace("k", " k")) + f", {what}",
        env=replaced(best.env, extra), config=replaced(best.config, schedule))
        for tag, steps, extra, schedule, what in (
            ("wheel-limited", "700k", (("wheel_limited_actions", True),), (),
             "wheel-limited actions"),
            ("actions2", "700k", actions2, (), "the last 2 actions"),
            ("actions2-curriculum", "700k", actions2, learn, "the last 2 actions, curriculum"),
            ("actions2", "850k", actions2, longer, "the last 2 actions"),
            ("actions2-curriculum", "850k", actions2, longer + learn,
             "the last 2 actions, curriculum"),
            ("actions2-seeds-5-9", "700k", actions2, LEANER_LOOP + (("seed", 5),),
             "the last 2 actions, seeds 5-9"),
            ("actions2-critic-movers", "700k", actions2 + (
                ("privileged", ("geodesic", "fidelity", "movers")),), LEANER_LOOP,
             "the last 2 actions, critics see the movers too"),
            ("actions2-wide", "700k", actions2, LEANER_LOOP + (("hidden", (128, 128)),),
             "the last 2 actions, 128 x 2"),
            ("actions2-96", "700k", actions2, LEANER_LOOP + hidden96, "the last 2 actions, 96 x 2"),
            ("actions2-96", "600k", actions2, LEANER_LOOP + hidden96 + (("total_steps", 600_000),),
             "the last 2 actions, 96 x 2"),
            ("actions2-96-curriculum", "700k", actions2, LEANER_LOOP + hidden96 + learn,
             "the last 2 actions, 96 x 2, curriculum"),
            ("actions2-mover-proximity", "700k", actions2 + MOVER_PROXIMITY, LEANER_LOOP,
             "the last 2 actions, mover proximity penalty"))]
    movers_only = next(c for c in grid if c.name.startswith("generalist-movers-hard-"))
    movers_expert = dataclasses.replace(
        movers_only, name=movers_only.name + "-actions2", env=replaced(movers_only.env, actions2),
        config=replaced(movers_only.config, LEANER_LOOP),
        label=movers_only.label + ", the last 2 actions")
    actions2_best = next(c for c in grid if c.name == best.name + "-actions2")
    grid += [movers_expert, dataclasses.replace(
        actions2_best, name=f"{actions2_best.name}-t-sac-movers", algo="t-sac",
        pretrained=movers_expert, config=replaced(actions2_best.config, LEANER_LOOP),
        label=f"{actions2_best.label}, FPTM fusion with the movers-only policy")]
    within = next(c for c in grid if c.name == f"{best.name.replace('700k', '600k')}-actions2-96")
    grid += [dataclasses.replace(
        within, name=f"{within.name}-distill-movers" + (f"-{weight:g}" if weight != 0.2 else "")
        + ("-on-movers" if where == "movers" else ""),
        algo="distill", pretrained=movers_expert, config=replaced(within.config, (
            ("distill", weight), ("distill_where", where))),
        label=f"{within.label}, distilled from the movers-only policy (weight {weight:g}"
              + (", on layouts with movers only)" if where == "movers" else ")"))
        for weight, where in ((0.2, "everywhere"), (1.0, "everywhere"), (1.0, "movers"),
                              (0.5, "movers"), (2.0, "movers"))]
    distilled = next(c for c in grid if c.name.endswith("-distill-movers-1-on-movers"))
    grid += [dataclasses.replace(
        distilled, name=distilled.name.replace("600k", "700k"),
        label=distilled.label.replace("600 k", "700 k"),
        config=replaced(distilled.config, (("total_steps", 700_000),)))]
    # teacher and student within the target's 10 minutes: 250 k steps of the movers-only source
    # (its own evaluations level off from about 250-300 k on), 450 k of the distilled student
    short_expert = dataclasses.replace(
        movers_expert, name=movers_expert.name.replace("500k", "250k"),
        config=replaced(movers_expert.config, (("total_steps", 250_000),)),
        label=movers_expert.label.replace("500 k", "250 k"))
    grid += [short_expert, dataclasses.replace(
        distilled, name=distilled.name.replace("600k", "450k").replace(
            "distill-movers", "distill-movers-250k"),
        pretrained=short_expert, config=replaced(distilled.config, (("total_steps", 450_000),)),
        label=distilled.label.replace("600 k", "450 k").replace(
            "movers-only policy", "movers-only policy of 250 k steps"))]
    # a CPU device per seed (``cpu_devices``): the 500 k source and the 600 k student again, and
    # the 600 k student of the 250 k source
    split = (("cpu_devices", 5),)
    split_experts = [dataclasses.replace(
        expert, name=f"{expert.name}-devices-5", config=replaced(expert.config, split),
        label=f"{expert.label}, 5 devices") for expert in (movers_expert, short_expert)]
    grid += split_experts + [dataclasses.replace(
        distilled, name=distilled.name.replace("distill-movers", f"distill-movers{tag}")
        + "-devices-5", pretrained=expert, config=replaced(distilled.config, split),
        label=distilled.label.replace("movers-only policy", f"movers-only policy{what}")
        + ", 5 devices")
        for expert, tag, what in zip(split_experts, ("", "-250k"), ("", " of 250 k steps"))]
    wide = next(c for c in grid if c.name.endswith("-700k-actions2-wide"))
    grid += [dataclasses.replace(wide, name=f"{wide.name}-devices-5",
                                 label=f"{wide.label}, 5 devices",
                                 config=replaced(wide.config, split))]
    # a 64 x 2 student, the source's width, for 500 k steps on five devices: new networks, or
    # the source's to start from (``distill_init``)
    grid += [dataclasses.replace(
        actions2_best, name=actions2_best.name.replace("700k", "500k")
        + f"-distill-movers-1-on-movers{tag}-devices-5", algo="distill",
        pretrained=split_experts[0], config=replaced(actions2_best.config, LEANER_LOOP + (
            ("total_steps", 500_000), ("distill", 1.0), ("distill_where", "movers")) + init
            + split),
        label=actions2_best.label.replace("700 k", "500 k") + ", distilled from the movers-only "
              f"policy (weight 1, on layouts with movers only){what}, 5 devices")
        for tag, init, what in (("", (), ""), ("-init", (("distill_init", True),),
                                                ", starting as its networks"))]
    # the 96 x 2 student cloning the source on the layouts with movers, the critics' filter off
    # (everywhere there, or within 1 m of a mover: ``distill_within``)
    grid += [dataclasses.replace(
        distilled, name=distilled.name.replace("-1-", f"-{weight:g}-") + "-unfiltered"
        + (f"-within-{within:g}m" if within else "") + "-devices-5", pretrained=split_experts[0],
        config=replaced(distilled.config, (("distill", weight), ("distill_filter", False))
                        + ((("distill_within", within),) if within else ()) + split),
        label=distilled.label.replace("weight 1,", f"weight {weight:g},")
        + ", without the critics' filter" + (f", within {within:g} m of a mover" if within else "")
        + ", 5 devices") for weight, within in ((1.0, None), (0.3, None), (1.0, 1.0), (1.0, 0.5),
                                                (0.5, 0.5), (1.0, 0.3), (0.7, 0.5))]
    near = next(c for c in grid if c.name.endswith("-unfiltered-within-0.5m-devices-5"))
    grid += [seeds_5_9(near),
             *[dataclasses.replace(near, name=near.name.replace("600k", f"{k}k"),
                                   label=near.label.replace("600 k", f"{k} k"),
                                   config=replaced(near.config, (("total_steps", k * 1000),)))
               for k in (450, 500)]]
    # the teacher driving 4 of the 16 envs on the layouts with movers (``teacher_envs``)
    grid += [dataclasses.replace(
        distilled, name=f"{distilled.name}-teacher-envs-4-devices-5", pretrained=split_experts[0],
        config=replaced(distilled.config, (("teacher_envs", 4),) + split),
        label=f"{distilled.label}, the teacher acting in 4 of the 16 envs there, 5 devices")]
    # the 0.5 m clone of the 250 k source, and replicates; the walls family twice; one device;
    # only where statics are beyond 0.5 m
    short_near = dataclasses.replace(
        near, name=near.name.replace("distill-movers", "distill-movers-250k"),
        pretrained=split_experts[1],
        label=near.label.replace("movers-only policy", "movers-only policy of 250 k steps"))
    half = next(c for c in grid
                if c.name.endswith("-0.5-on-movers-unfiltered-within-0.5m-devices-5"))
    grid += [short_near, seeds_5_9(short_near), seeds_5_9(half),
        dataclasses.replace(
            near, name=f"{near.name}-walls-2x",
            env=replaced(near.env, (("worlds", WALLS_2X), ("random_layouts", 48))),
            label=near.label.replace(
                "3 of 7 layouts movers at difficulty 1",
                "3 of 8 layouts movers at difficulty 1, 2 of 8 walls (48 layouts)")),
        dataclasses.replace(near, name=near.name.replace("-devices-5", "-one-device"),
                            config=replaced(near.config, (("cpu_devices", None),)),
                            label=near.label.replace("5 devices", "one device")),
        dataclasses.replace(
            near, name=near.name.replace("-within-0.5m-", "-within-0.5m-statics-beyond-0.5m-"),
            config=replaced(near.config, (("distill_statics_beyond", 0.5),)),
            label=near.label.replace("mover,", "mover with every static obstacle beyond 0.5 m,"))]
    # a memory of the episode's progress in the student's input (the source has none), for the
    # walls' timeouts: the 0.5 m clones at weight 1.0 and 0.5, and the 500 k one (also with twice
    # the horizon); replicates
    near_500k = next(c for c in grid if c.name == near.name.replace("600k", "500k"))
    remembering = [dataclasses.replace(
        c, name=f"{c.name}-progress-{steps}", env=replaced(c.env, (("progress_memory", steps),)),
        label=f"{c.label}, a progress memory of {steps} steps")
        for c, steps in ((near, PROGRESS), (half, PROGRESS), (near_500k, PROGRESS),
                         (near_500k, 2 * PROGRESS))]
    grid += remembering + [seeds_5_9(remembering[0]), seeds_5_9(remembering[2])]
    # where the robot has been, beside the progress memory (the walls' timeouts are searches
    # along a wall that turn back before its gap): the 500 k clone and its replicate
    trailing = dataclasses.replace(
        remembering[2], name=f"{remembering[2].name}-trail-{TRAIL}",
        env=replaced(remembering[2].env, (("trail_memory", TRAIL),)),
        label=f"{remembering[2].label}, a trail memory of {TRAIL} steps")
    grid += [trailing, seeds_5_9(trailing), dataclasses.replace(  # a longer trail
        trailing, name=trailing.name.replace(f"-trail-{TRAIL}", f"-trail-{3 * TRAIL}"),
        env=replaced(trailing.env, (("trail_memory", 3 * TRAIL),)),
        label=trailing.label.replace(f"trail memory of {TRAIL}", f"trail memory of {3 * TRAIL}"))]
    # the widest opening of the full scan around each beam (the gaps between the sparse beams)
    opening = dataclasses.replace(
        remembering[2], name=f"{remembering[2].name}-openings",
        env=replaced(remembering[2].env, (("openings", True),)),
        label=f"{remembering[2].label}, the scan's openings")
    grid += [opening, seeds_5_9(opening)]
    return [grid[5]] if quick else grid


UNSHAPED = (("reward", "potential"), ("goals_per_scene", None))
"""Test options of a cell trained with the geodesic reward: the tests draw their goals as every
other cell's do (the geodesic reward draws them from 32 goal points per layout; the reward itself
changes no success)."""


def unshaped(c: Cell) -> tuple:
    """The options ``c``'s tests put over its own: ``UNSHAPED`` for a geodesic cell, and without
    the critics' path features, which read the geodesic fields (the policy never sees them)."""
    env = dict(c.env)
    if env.get("reward") != "geodesic":
        return ()
    if "privileged" not in env:
        return UNSHAPED
    return UNSHAPED + (("privileged", tuple(n for n in env["privileged"] if n != "geodesic")),)


def tests(budget: Budget, quick: bool, undo: tuple = ()) -> list[tuple[str, str, tuple, int]]:
    """(name, scenario, env options, trials per layout) of every test of a cell, each with
    ``undo`` (``unshaped``) first (quick: both held-out pools, the first arena with DR off, one
    imperfection alone: each table gets a column)."""
    layouts = dict(budget.env).get("random_layouts", LAYOUTS)
    held = (("worlds", MIXED), ("layout_seed", HELD_OUT_SEED), ("random_layouts", layouts),
            ("difficulty", HELD_OUT_DIFFICULTY), ("family_difficulty", ()))
    per_arena = 4 if quick else 100
    per_layout = 2 if quick else 10
    off, on = (("randomize", ()),), (("randomize", RANDOMIZE),)  # replacing the run's own
    out = [("held-out", "random", held + off, per_layout),
           ("held-out-dr", "random", held + on, per_layout)]
    for arena in budget.scenarios[:1] if quick else budget.scenarios:
        out += [(arena, arena, off, per_arena)] + ([] if quick else [(f"{arena}-dr", arena, on,
                                                                      per_arena)])
    for arena in [a for a in ("c", "f") if a in budget.scenarios] or list(budget.scenarios[-1:]):
        out += [(f"{arena}-{name}", arena, (("randomize", ranges),), per_arena)
                for name, ranges in (ALONE[1:2] if quick else ALONE)]
    return [(name, sc, undo + env, k) for name, sc, env, k in out]


def pool_reports(c: Cell, budget: Budget, runs: Path, quick: bool) -> dict[str, dict[str, Any]]:
    """Every test's ``evaluate_pool`` report of cell ``c``, cached in its folder as
    ``pools.json`` (reused while newer than the run's summary and made by the same tests)."""
    run_dir = runs / c.name
    cache = run_dir / "pools.json"
    todo = tests(budget, quick, unshaped(c))
    made_by = json.loads(json.dumps(todo))  # as JSON reads it back: lists
    if cache.is_file() and cache.stat().st_mtime >= (run_dir / SUMMARY).stat().st_mtime:
        cached = json.loads(cache.read_text())
        if cached.get("tests") == made_by:
            return cached["reports"]
    saved = read_config(run_dir)
    trained = Sweep(saved.config, saved.runs)
    reports = {}
    for name, scenario, env, per_layout in todo:
        t0 = time.time()
        reports[name] = evaluate_pool(run_dir, scenario, env, per_layout, trained=trained)
        print(f"  {c.name} on {name}: S {reports[name]['success']:.3f} "
              f"({time.time() - t0:.0f} s)", flush=True)
    write_atomic(cache, json.dumps({"tests": made_by, "reports": reports}, indent=1).encode())
    return reports


def _cell(report: dict, key: str) -> tuple[float, float]:
    return mean_ci95([r[key] for r in report["runs"]])


def rows_of(cs: Sequence[Cell], reports: dict[str, dict], runs: Path,
            names: Sequence[str], keys: Sequence[str]) -> list[dict[str, Any]]:
    rows = []
    for c in cs:
        summary = json.loads((runs / c.name / SUMMARY).read_text())
        row: dict[str, Any] = {"scenario": c.scenario, "label": c.label, "seeds": len(reports[c.name][names[0]]["runs"]),
                               "train_s": summary.get("wall_time", float("nan")),
                               "start_s": summary.get("startup_s", float("nan"))}
        for name in names:
            for key in keys:
                row[f"{name}_{key}"], row[f"{name}_{key}_ci95"] = _cell(reports[c.name][name], key)
        rows.append(row)
    return rows


def family_rows(cs: Sequence[Cell], reports: dict[str, dict]) -> list[dict[str, Any]]:
    """Per training setup, the held-out success of each world family (DR off and on): the pool's
    layout i is of family ``FAMILIES[i % len(FAMILIES)]``, as ``envs.worlds`` cycles them."""
    rows = []
    for c in cs:
        row: dict[str, Any] = {"scenario": c.scenario, "label": c.label}
        for test in ("held-out", "held-out-dr"):
            per = np.array([r["per_layout"] for r in reports[c.name][test]["runs"]])  # (runs, S)
            for i, family in enumerate(FAMILIES):
                key, of_family = f"{test}_{family}", per[:, i::len(FAMILIES)]
                row[key], row[f"{key}_ci95"] = mean_ci95(of_family.mean(axis=1)) \
                    if of_family.size else (float("nan"), float("nan"))
        rows.append(row)
    return rows


def main(argv=None) -> int:
    p = parser("Generalist: procedural worlds, randomisation, curriculum")
    add_only(p, "cells")
    args = p.parse_args(argv)
    if args.preset not in (None, "recipe"):
        p.error(f"--preset {args.preset}: the generalist trains with the recipe preset")
    args.preset = None  # not a subfolder: this entry point has one learner
    _, out, runs = setup(args)  # the results and runs folders; the budget is this file's
    budget = QUICK_BUDGET if args.quick else FULL
    if args.reward == "paper":
        budget = dataclasses.replace(budget, env=budget.env + PAPER_REWARD)
    t0 = time.time()
    enable_cache()
    cs = order = cells(args.quick)
    if args.only:
        check_only(p, args.only, [c.name for c in cs], out / "generalist")
        cs = [c for c in cs if c.name in args.only]
    trained = train_cells(cs, budget, runs, args.jobs)
    reports = {c.name: pool_reports(c, budget, runs, args.quick) for c in cs}
    names = [t[0] for t in tests(budget, args.quick)]

    labels = [c.label for c in order]

    def table(rows: list, stem: str) -> list:  # with --only, the table's other rows kept
        return replace_rows(out / stem, rows, labels, "label") if args.only else rows

    held = table(rows_of(cs, reports, runs, ["held-out", "held-out-dr"], ["success", "cvar"]),
                 "generalist")
    write_table(held, [("label", "training", 0), ("seeds", "seeds", 0),
                       ("held-out_success", "S, DR off", 3), ("held-out_cvar", "CVaR-10%, DR off", 3),
                       ("held-out-dr_success", "S, DR on", 3), ("held-out-dr_cvar", "CVaR-10%, DR on", 3),
                       ("train_s", "train s", 0), ("start_s", "start s", 0)],
                out / "generalist", "Held-out layouts (every family, layout_seed 1000)")
    families = table(family_rows(cs, reports), "generalist_families")
    write_table(families, [("label", "training", 0)] + [
        (f"{t}_{f}", f"{f}{', DR on' if t.endswith('dr') else ''}", 2)
        for t in ("held-out", "held-out-dr") for f in FAMILIES],
        out / "generalist_families", "Held-out success per world family, DR off and on")
    arena_names = [n for n in names if n.removesuffix("-dr") in budget.scenarios]
    zero = table(rows_of(cs, reports, runs, arena_names, ["success"]), "generalist_zero_shot")
    write_table(zero, [("label", "training", 0)] + [(f"{n}_success", n, 2) for n in arena_names],
                out / "generalist_zero_shot", "Zero-shot success on (a)-(f): DR off, DR on (-dr)")
    alone = [n for n in names if n not in arena_names and not n.startswith("held-out")]
    sens = table(rows_of(cs, reports, runs, alone, ["success"]), "generalist_sensitivity")
    write_table(sens, [("label", "training", 0)] + [(f"{n}_success", n, 2) for n in alone],
                out / "generalist_sensitivity", "Each imperfection alone at its maximum")
    write_timing(out, "generalist", time.time() - t0, replace=trained > 0 and not args.only)
    print(f"generalist: {out / 'generalist'}.md ({time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
