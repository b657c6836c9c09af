"""Env throughput: env-steps/s of ``envs.NavEnv.step`` against JaxNav (jaxmarl), in one run.

A cell times ``jax.jit(lax.scan)`` over ``steps`` steps of ``jax.vmap(env.step)`` on ``num_envs``
envs with uniform random actions drawn inside the scan (``harness.Cell``: compiled ahead, one
warm-up call, the median of ``--repeats`` repeats of at least ``--min-time`` seconds). Cells
that are compared are timed interleaved in one group, so they share the machine's load: the
(observation, reward) variants of one (scenario, beams, num_envs), and at each ``--peer-envs``
the cell of ours on (b) at 41 beams (raw observation, plain reward) with JaxNav's ``step`` (with
its reset) and ``step_env`` (without). Ratios are taken by ``harness.comparisons``, which refuses
a pair timed under different loads. What is timed on each side and the targets:
``benchmarks/README.md``.

The peer lives in its own virtualenv so the main one stays as it is (verified: jax 0.10.2, jaxlib
0.10.2, jaxmarl 0.2.0, brax 0.14.2, flax 0.12.8)::

    python3 -m venv .venv-bench                 # .venv* is gitignored
    .venv-bench/bin/pip install -e ".[bench]"   # the project and jaxmarl
    .venv-bench/bin/python benchmarks/env_throughput.py            # full grid, ~30 min on 2 cores
    .venv-bench/bin/python benchmarks/env_throughput.py --quick    # tiny grid, ~2 min

Run with an interpreter that lacks jaxmarl (or where it fails to import), the peer is reported
as unavailable with the reason; the run does not fail. Subsets: ``--envs 1024,4096 --beams 41
--scenarios b,f --steps 50``; ``--no-peer`` skips JaxNav. The cost of the observation and reward
modes (``benchmarks/results/env_observation_reward_cost.json``)::

    python benchmarks/env_throughput.py --envs 1024,4096 --beams 60 --scenarios b --no-peer \\
        --observations raw,biom --rewards plain,ibrm,potential \\
        --out benchmarks/results/env_observation_reward_cost.json

Output: tables on stdout, JSON at ``benchmarks/results/env_throughput.json`` (``--out``; it
records its command); ``--report`` reprints one.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
import traceback
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp

import envs
from harness import LOAD_TOLERANCE, ROOT, Cell, comparisons, compile_ahead, int_list, \
    run_interleaved, run_meta, write_json

try:  # the peer is optional: the bench extra, in its own virtualenv
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import jaxmarl
        from jaxmarl.environments.jaxnav import JaxNav
except Exception as exc:  # ImportError, or a jaxmarl that breaks on this jax at import time
    JaxNav, PEER_MISSING = None, (
        f"jaxmarl not importable with jax {jax.__version__} in {sys.executable}: "
        f"{type(exc).__name__}: {exc}. Install it as the docstring says")
else:
    PEER_MISSING = None

DEFAULT_OUT = ROOT / "benchmarks" / "results" / "env_throughput.json"
FULL = dict(envs=(1, 64, 256, 1024, 4096, 16384), beams=(41, 360), scenarios="abcdef",
            steps=100, repeats=5, min_time=0.3, peer_envs=(1, 64, 256, 1024, 4096), peer_steps=20)
QUICK = dict(envs=(256, 1024), beams=(41,), scenarios="b", steps=20, repeats=3, min_time=0.05,
             peer_envs=(256,), peer_steps=10)
PEER_BEAMS = 40
BASE_VARIANT = ("raw", "plain")
"""The (observation, reward) that the targets and the JaxNav comparison use."""
TARGET_STEPS_41 = 1_000_000
TARGET_STEPS_360 = 150_000
TARGET_RATIO = 50.0
TARGET_MIN_ENVS = 1024
CONTENDED_CORES = 0.25
"""A cell timed while other processes kept more than this many cores busy is marked '~'."""


# ------------------------------------------------------------------------------------ cells
def zero_stats(n: int):
    return jnp.zeros(n, jnp.float32), jnp.zeros(n, jnp.float32)


def add_stats(stats, reward, done):
    return stats[0] + jnp.asarray(reward, jnp.float32), stats[1] + jnp.asarray(done, jnp.float32)


def scan_cell(name: str, body, carry, num_envs: int, steps: int, **meta) -> Cell:
    """A cell calling ``lax.scan(body)`` over ``steps`` steps of ``num_envs`` envs; the carry's
    last entry is ``(reward_sum, done_count)``, each (num_envs,), so nothing is dead code."""
    def chunk(c):
        return jax.lax.scan(lambda c, _: (body(c), None), c, None, length=steps)[0]

    compiled, compile_s = compile_ahead(chunk, carry)
    return Cell(name, compiled, carry, num_envs * steps, compile_s, num_envs=num_envs,
                steps=steps, **meta)


def ours_cell(scenario: str, beams: int, num_envs: int, observation: str, reward: str,
              args) -> Cell:
    """``jax.vmap(NavEnv.step)``: actuators, collision, reward, auto-reset, observation."""
    env = envs.make(scenario, obs_beams=beams, observation=observation, reward=reward)
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(args.seed), num_envs))
    step = jax.vmap(env.step)

    def body(carry):
        state, key, stats = carry
        key, k_act = jax.random.split(key)
        action = jax.random.uniform(k_act, (num_envs, env.action_size), jnp.float32, -1.0, 1.0)
        state = step(state, action)
        return state, key, add_stats(stats, state.reward, state.done)

    carry = (state, jax.random.key(args.seed + 1), zero_stats(num_envs))
    return scan_cell(f"ours ({scenario}) {beams} beams {observation}+{reward} {num_envs} envs",
                     body, carry, num_envs, args.steps, side="ours", scenario=scenario,
                     obs_beams=beams, observation=observation, reward=reward,
                     observation_size=env.observation_size)


def peer_cell(num_envs: int, reset: bool, args) -> Cell:
    """JaxNav, one agent, ``PEER_BEAMS`` beams: ``vmap(env.step)`` (auto-reset: under vmap its
    ``select`` runs a full reset every step) or ``vmap(env.step_env)`` (no reset)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # its map-range and scatter-dtype warnings, at trace time
        env = JaxNav(num_agents=1, lidar_num_beams=PEER_BEAMS)
        agent = env.agents[0]
        space = env.action_spaces[agent]
        low, high = jnp.asarray(space.low, jnp.float32), jnp.asarray(space.high, jnp.float32)
        obs, state = jax.jit(jax.vmap(env.reset))(
            jax.random.split(jax.random.key(args.seed), num_envs))
        step = jax.vmap(env.step if reset else env.step_env)

        def body(carry):
            obs, state, key, stats = carry
            key, k_act, k_step = jax.random.split(key, 3)
            u = jax.random.uniform(k_act, (num_envs, 2), jnp.float32)
            actions = {agent: low + (high - low) * u}
            obs, state, reward, done, _ = step(jax.random.split(k_step, num_envs), state, actions)
            return obs, state, key, add_stats(stats, reward[agent], done["__all__"])

        carry = (obs, state, jax.random.key(args.seed + 1), zero_stats(num_envs))
        return scan_cell(f"JaxNav {'step' if reset else 'step_env'} {num_envs} envs", body,
                         carry, num_envs, args.peer_steps, side="peer", reset=reset,
                         observation_size=int(obs[agent].shape[-1]))


def plan(args) -> list[list[tuple]]:
    """Groups of cells to time interleaved; a cell is ``("ours", scenario, beams, num_envs,
    observation, reward)`` or ``("peer", num_envs, reset)``."""
    variants = [(o, r) for o in args.observations for r in args.rewards]
    groups = {(sc, beams, n): [("ours", sc, beams, n, *v) for v in variants]
              for sc in args.scenarios for beams in args.beams for n in args.envs}
    if JaxNav is not None and not args.no_peer:
        for n in args.peer_envs:
            group = groups.setdefault(("b", 41, n), [])
            if ("ours", "b", 41, n, *BASE_VARIANT) not in group:
                group.insert(0, ("ours", "b", 41, n, *BASE_VARIANT))
            group += [("peer", n, mode == "reset") for mode in args.peer_modes]
    return list(groups.values())


def build_cell(spec: tuple, args) -> Cell:
    try:
        return ours_cell(*spec[1:], args) if spec[0] == "ours" else peer_cell(*spec[1:], args)
    except Exception as exc:  # OOM or a bad option: record it, keep going
        traceback.print_exc()
        meta = (dict(side="ours", scenario=spec[1], obs_beams=spec[2], num_envs=spec[3],
                     observation=spec[4], reward=spec[5]) if spec[0] == "ours" else
                dict(side="peer", num_envs=spec[1], reset=spec[2]))
        return Cell.failed(" ".join(map(str, spec)), exc, **meta)


def row_of(cell: Cell) -> dict:
    """The cell's result with env-step names: ``steps_per_s`` (median repeat), ``_min``,
    ``_max``, ``_repeats`` (each repeat's, in order), ``steps_per_cpu_s``; and the episodes the
    envs finished over every call (warm-up included)."""
    row = cell.result()
    if "error" in row:
        return row
    total_steps = cell.ops * (1 + row["calls_per_repeat"] * row["repeats"])
    dones = float(jnp.sum(cell.carry[-1][1]))
    return dict(row, steps_per_s=row["rate_per_s"], steps_per_s_min=1 / row["seconds_per_op_max"],
                steps_per_s_max=1 / row["seconds_per_op_min"],
                steps_per_s_repeats=[1 / t for t in row["seconds_per_op_repeats"]],
                seconds_per_call=row["seconds_per_op"] * cell.ops,
                steps_per_cpu_s=row["ops_per_cpu_s"], episodes_done=dones,
                mean_episode_steps=total_steps / dones if dones else None)


def measure(args) -> list[dict]:
    rows = []
    for group in plan(args):
        cells = [build_cell(spec, args) for spec in group]
        run_interleaved(cells, args.repeats, args.min_time, ", ".join(c.name for c in cells))
        for c in cells:
            rows.append(row_of(c))
            print(f"{c.name}: {progress(rows[-1])}", flush=True)
        del cells  # free the group's env states before the next one
    return rows


# ------------------------------------------------------------------------------------ analysis
def find(rows: list, **match) -> dict | None:
    return next((r for r in rows if all(r.get(k) == v for k, v in match.items())), None)


def timed(rows: list, **match) -> list:
    return [r for r in rows if "steps_per_s" in r and all(r.get(k) == v for k, v in match.items())]


def base(rows: list) -> list:
    """Our rows of the ``BASE_VARIANT`` observation and reward."""
    return [r for r in rows if (r.get("observation"), r.get("reward")) == BASE_VARIANT]


def peer_comparisons(ours: list, peer_rows: list) -> list:
    """Ours on (b) at 41 beams against JaxNav with and without its reset, at each num_envs."""
    pairs = []
    for n in sorted({r["num_envs"] for r in peer_rows}):
        o = find(base(ours), scenario="b", obs_beams=41, num_envs=n)
        for reset in (True, False):
            p = find(peer_rows, num_envs=n, reset=reset)
            if p is not None:
                pairs.append((dict(num_envs=n, jaxnav="step (with reset)" if reset else
                                   "step_env (no reset)"), o, p))
    return comparisons(pairs, "steps_per_s")


def variant_costs(ours: list) -> dict | None:
    """With several (observation, reward) variants (on one scenario and beam count, as
    ``parse_args`` requires): per variant,
    ``env_steps_per_s[variant][num_envs]`` (median repeat), ``repeats[variant]`` (each
    interleaved repeat's ``{num_envs: rate}``) and ``slowdown_vs_raw_plain`` (raw+plain's rate
    over the variant's, refused where their loads differ); else None."""
    variants = list(dict.fromkeys((r["observation"], r["reward"]) for r in ours))
    if len(variants) < 2:
        return None
    name = {v: "_".join(v) for v in variants}
    envs_ = sorted({r["num_envs"] for r in ours})
    rates = {name[v]: {str(n): r["steps_per_s"] for n in envs_ for r in
                       timed(ours, observation=v[0], reward=v[1], num_envs=n)} for v in variants}
    repeats = {}
    for v in variants:
        per_n = {n: timed(ours, observation=v[0], reward=v[1], num_envs=n) for n in envs_}
        count = min((len(r[0]["steps_per_s_repeats"]) for r in per_n.values() if r), default=0)
        repeats[name[v]] = [{str(n): r[0]["steps_per_s_repeats"][i] for n, r in per_n.items() if r}
                            for i in range(count)]
    pairs = [(dict(variant=name[v], num_envs=n),
              find(ours, observation=BASE_VARIANT[0], reward=BASE_VARIANT[1], num_envs=n),
              find(ours, observation=v[0], reward=v[1], num_envs=n))
             for v in variants if v != BASE_VARIANT for n in envs_]
    slowdown = {}
    for c in comparisons(pairs, "steps_per_s"):
        slowdown.setdefault(c["variant"], {})[str(c["num_envs"])] = (
            c["ratio"] if c["ratio"] is not None else f"refused: {c['refused']}")
    return dict(env_steps_per_s=rates, repeats=repeats, slowdown_vs_raw_plain=slowdown,
                note="the variants of one num_envs timed interleaved (every repeat visits each "
                     "once); env_steps_per_s: the median over the repeats; repeats: each repeat's "
                     "rate; slowdown: raw+plain's rate / the variant's, refused where the loads "
                     f"differ beyond {LOAD_TOLERANCE}; the load of each cell is in its row")


def best(rows: list, min_envs: int = 0) -> dict | None:
    """The fastest of ``rows`` with num_envs >= ``min_envs``."""
    cands = [r for r in rows if "steps_per_s" in r and r["num_envs"] >= min_envs]
    return max(cands, key=lambda r: r["steps_per_s"]) if cands else None


def targets(ours: list, peer: dict) -> list:
    out = []

    def add(name, threshold, measured, at, official, note=""):
        out.append(dict(target=name, threshold=threshold, measured=measured, at_num_envs=at,
                        met=None if measured is None else measured >= threshold,
                        official=official, note=note))

    mine = base(ours)
    for beams, thr in ((41, TARGET_STEPS_41), (360, TARGET_STEPS_360)):
        for sc in sorted({r["scenario"] for r in mine}, key=lambda s: (s != "b", s)):
            rows = timed(mine, scenario=sc, obs_beams=beams)
            top = best(rows, TARGET_MIN_ENVS)
            worst = [r["steps_per_s"] for r in rows if r["num_envs"] >= TARGET_MIN_ENVS]
            note = f"worst at >= {TARGET_MIN_ENVS} envs: {fmt_rate(min(worst))}" if worst else \
                f"not measured (needs >= {TARGET_MIN_ENVS} envs at {beams} beams)"
            add(f"ours ({sc}) {beams} beams, >= {TARGET_MIN_ENVS} envs", thr,
                top and top["steps_per_s"], top and top["num_envs"], sc == "b", note)
    o = best(timed(mine, scenario="b", obs_beams=41))
    p = best(timed(peer.get("rows", []), reset=True))
    cmp = comparisons([({}, o, p)], "steps_per_s")[0]
    if not peer.get("available"):
        note = f"JaxNav unavailable: {peer.get('reason')}"
    elif o is None or p is None:
        note = "not measured (needs ours (b) 41 beams and JaxNav with reset)"
    else:
        note = (f"ours (b) 41 beams best {fmt_rate(o['steps_per_s'])} at {o['num_envs']} envs / "
                f"JaxNav 40 beams with reset best {fmt_rate(p['steps_per_s'])} at "
                f"{p['num_envs']} envs" + (f"; refused: {cmp['refused']}" if cmp["refused"] else ""))
    add("ours / JaxNav, best vs best", TARGET_RATIO, cmp["ratio"], None, True, note)
    return out


# ------------------------------------------------------------------------------------ report
def fmt_rate(x) -> str:
    if x is None:
        return "-"
    if x >= 1e6:
        return f"{x / 1e6:.2f}M"
    if x >= 1e3:
        return f"{x / 1e3:.1f}k"
    return f"{x:.0f}"


def contended(row: dict) -> bool:
    other = row.get("other_cores_busy")
    return other is not None and other > CONTENDED_CORES


def cell_text(row: dict | None, key: str = "steps_per_s") -> str:
    if row is None:
        return "-"
    if "error" in row:
        return "error"
    return fmt_rate(row[key]) + ("~" if contended(row) else "")


def progress(row: dict) -> str:
    if "error" in row:
        return "error: " + row["error"]
    others = "?" if row["other_cores_busy"] is None else f"{row['other_cores_busy']:.2f}"
    return (f"{fmt_rate(row['steps_per_s']):>8} env-steps/s (min {fmt_rate(row['steps_per_s_min'])}, "
            f"max {fmt_rate(row['steps_per_s_max'])}; compile {row['compile_s']:.1f} s; "
            f"{row['calls_per_repeat']} calls/repeat; {fmt_rate(row['steps_per_cpu_s'])} per "
            f"CPU-s, cpu share {row['cpu_share']:.2f}, others busy {others} cores, "
            f"load {row['loadavg_1min'][0]:.1f}-{row['loadavg_1min'][1]:.1f})")


def print_grid(ours: list, key: str) -> None:
    cols = sorted({r["num_envs"] for r in ours})
    head = f"{'scenario':>8} {'beams':>5} {'obs+reward':>15} | " + " ".join(f"{n:>8}" for n in cols)
    print(head)
    print("-" * len(head))
    for sc, beams, obs, rew in sorted(dict.fromkeys(
            (r["scenario"], r["obs_beams"], r["observation"], r["reward"]) for r in ours)):
        cells = [cell_text(find(ours, scenario=sc, obs_beams=beams, observation=obs, reward=rew,
                                num_envs=n), key) for n in cols]
        print(f"{sc:>8} {beams:>5} {obs + '+' + rew:>15} | " + " ".join(f"{c:>8}" for c in cells))


def print_report(result: dict) -> None:
    ours, peer, meta = result["ours"], result["peer"], result["meta"]
    print()
    print(f"env throughput, env-steps/s, median of {meta['repeats']} repeats, compile excluded; "
          f"jax {meta['jax']} on {meta['device']} ({meta['cpu_count']} CPUs, {meta['processor']})")
    print(f"ours: envs.NavEnv.step (auto-reset), {meta['steps']} steps per scan; '~': other "
          f"processes kept > {CONTENDED_CORES} core busy while the cell was timed (a lower bound)")
    print_grid(ours, "steps_per_s")
    print("env-steps per CPU-second of this process (less sensitive to other load)")
    print_grid(ours, "steps_per_cpu_s")
    for r in ours + peer.get("rows", []):
        if "error" in r:
            print(f"  error ({r['name']}): {r['error']}")
    if "slowdown_vs_raw_plain" in result:
        print()
        print("slowdown of each variant vs raw+plain (same num_envs, timed interleaved)")
        for name, per_n in result["slowdown_vs_raw_plain"].items():
            print(f"  {name:<16} " + "  ".join(
                f"{n} envs: " + (f"{v:.2f}x" if isinstance(v, float) else v)
                for n, v in per_n.items()))

    print()
    if not peer["available"]:
        print(f"peer JaxNav: unavailable: {peer['reason']}")
    else:
        print(f"peer JaxNav (jaxmarl {peer['jaxmarl']}), {PEER_BEAMS} beams, 1 agent, "
              f"{meta['peer_steps']} steps per scan")
        print(f"ours (b) 41 beams raw+plain vs JaxNav, same num_envs, timed interleaved; a ratio "
              f"is refused where the loads differ beyond {LOAD_TOLERANCE}")
        head = f"{'envs':>6} {'JaxNav':>20} | {'ours':>8} {'JaxNav':>8} {'ratio':>7} | load ours / JaxNav"
        print(head)
        print("-" * len(head))
        for c in result["comparison"]:
            ratio = f"{c['ratio']:.0f}x" if c["ratio"] else "refused"
            load = "" if "a_load" not in c else (
                f"{c['a_load']['loadavg_1min']:.1f} / {c['b_load']['loadavg_1min']:.1f}")
            print(f"{c['num_envs']:>6} {c['jaxnav']:>20} | {fmt_rate(c['a']):>8} "
                  f"{fmt_rate(c['b']):>8} {ratio:>7} | {load}"
                  + (f"  ({c['refused']})" if c["refused"] else ""))

    print()
    print("targets (reported, not asserted; * = the official target)")
    for t in result["targets"]:
        if t["measured"] is None:
            got, met = "-", "n/a"
        else:
            got = f"{t['measured']:.0f}x" if "JaxNav" in t["target"] else fmt_rate(t["measured"])
            met = "MET" if t["met"] else "NOT MET"
        thr = f"{t['threshold']:.0f}x" if "JaxNav" in t["target"] else fmt_rate(t["threshold"])
        at = f" at {t['at_num_envs']} envs" if t["at_num_envs"] else ""
        star = "*" if t["official"] else " "
        print(f"{star} {t['target']:<38} >= {thr:>6}: {got:>7}{at:<16} {met:<7}  {t['note']}")
    print()
    rows = [r for r in ours + peer.get("rows", []) if "steps_per_s" in r]
    if rows:
        loads = [x for r in rows for x in r["loadavg_1min"]]
        print(f"{sum(map(contended, rows))} of {len(rows)} cells timed while other processes kept "
              f"> {CONTENDED_CORES} core busy ('~': lower bounds); 1-min load average "
              f"{min(loads):.1f}-{max(loads):.1f} on {meta['cpu_count']} CPUs")
    print(f"wall time {meta['wall_s']:.0f} s; JSON: {meta['out']}")


# ------------------------------------------------------------------------------------ main
def words(text: str, allowed, flag: str) -> tuple:
    vals = tuple(w.strip() for w in text.split(",") if w.strip())
    bad = sorted(set(vals) - set(allowed))
    if not vals or bad:
        raise argparse.ArgumentTypeError(f"{flag} {text!r}: unknown {bad}; allowed: "
                                         f"{', '.join(allowed)}")
    return vals


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="tiny grid (overridden by explicit flags)")
    p.add_argument("--envs", type=int_list, help=f"num_envs list, default {FULL['envs']}")
    p.add_argument("--beams", type=int_list, help=f"obs_beams list, default {FULL['beams']}")
    p.add_argument("--scenarios", help="scenarios, e.g. 'b' or 'a,b,f' (default all of a-f)")
    p.add_argument("--steps", type=int, help=f"scan length per call, default {FULL['steps']}")
    p.add_argument("--repeats", type=int, help=f"timed repeats (median reported), default {FULL['repeats']}")
    p.add_argument("--min-time", type=float, help=f"seconds per repeat at least, default {FULL['min_time']}")
    p.add_argument("--observations", default="raw",
                   help="observation modes joined by ',' (raw, biom; default raw)")
    p.add_argument("--rewards", default="plain",
                   help="reward modes joined by ',' (plain, ibrm, potential; default plain)")
    p.add_argument("--no-peer", action="store_true", help="skip JaxNav")
    p.add_argument("--peer-envs", type=int_list, help=f"JaxNav num_envs list, default {FULL['peer_envs']}")
    p.add_argument("--peer-steps", type=int, help=f"JaxNav scan length, default {FULL['peer_steps']}")
    p.add_argument("--peer-modes", default="reset,noreset",
                   help="JaxNav steps to time: 'reset' (env.step), 'noreset' (env.step_env)")
    p.add_argument("--report", action="store_true", help="only print the tables of an existing --out file")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"JSON path, default {DEFAULT_OUT}")
    args = p.parse_args(argv)
    base_ = QUICK if args.quick else FULL
    for name in ("envs", "beams", "steps", "repeats", "min_time", "peer_envs", "peer_steps"):
        if getattr(args, name) is None:
            setattr(args, name, base_[name])
    scen = args.scenarios if args.scenarios is not None else base_["scenarios"]
    args.scenarios = tuple(s for s in scen.replace(",", "") if not s.isspace())
    try:
        args.observations = words(args.observations, ("raw", "biom"), "--observations")
        args.rewards = words(args.rewards, ("plain", "ibrm", "potential"), "--rewards")
        args.peer_modes = words(args.peer_modes, ("reset", "noreset"), "--peer-modes")
    except argparse.ArgumentTypeError as exc:
        p.error(str(exc))
    if args.steps < 1 or args.peer_steps < 1 or args.repeats < 1 or args.min_time < 0:
        p.error("--steps, --peer-steps and --repeats must be >= 1, --min-time >= 0")
    if len(args.observations) * len(args.rewards) > 1 and len(args.scenarios) * len(args.beams) > 1:
        p.error("several --observations/--rewards need one scenario and one --beams value "
                f"(got scenarios {','.join(args.scenarios)}, beams {args.beams})")
    bad = sorted(set(args.scenarios) - set(envs.SCENARIOS))
    if bad:
        p.error(f"unknown scenario(s) {bad}; allowed: {', '.join(envs.SCENARIOS)}")
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    if args.report:  # the ratios and targets recomputed, so that the rules in force apply
        result = json.loads(args.out.read_text())
        result["meta"]["out"] = str(args.out)
        ours, peer = result["ours"], result["peer"]
        result.update(comparison=peer_comparisons(ours, peer["rows"]), targets=targets(ours, peer),
                      **(variant_costs(ours) or {}))
        print_report(result)
        return result
    t_start = time.perf_counter()
    meta = run_meta(steps=args.steps, repeats=args.repeats, min_time=args.min_time,
                    seed=args.seed, peer_steps=args.peer_steps, out=str(args.out),
                    timing="jit(lax.scan) of vmap(step) with uniform random actions; AOT "
                           "compile excluded; one warm-up call; median over repeats of "
                           "num_envs*steps/seconds_per_call; compared cells interleaved")
    rows = measure(args)
    ours = [r for r in rows if r["side"] == "ours"]
    peer = dict(name="JaxNav (jaxmarl)", beams=PEER_BEAMS, num_agents=1,
                settings="jaxmarl defaults otherwise: map Grid-Rand-Poly 11x11 fill 0.3, "
                         "lidar_range_resolution 0.05, lidar_max_range 6.0, dt 0.1, max_steps 500",
                rows=[r for r in rows if r["side"] == "peer"])
    if args.no_peer:
        peer.update(available=False, reason="skipped (--no-peer)")
    elif JaxNav is None:
        peer.update(available=False, reason=PEER_MISSING)
    elif peer["rows"] and all("error" in r for r in peer["rows"]):
        peer.update(available=False, jaxmarl=jaxmarl.__version__,
                    reason=f"every JaxNav cell failed: {peer['rows'][0]['error']}")
    else:
        peer.update(available=True, reason=None, jaxmarl=jaxmarl.__version__)
    meta["wall_s"] = time.perf_counter() - t_start
    meta["loadavg_end"] = list(os.getloadavg())
    result = dict(meta=meta, ours=ours, peer=peer, comparison=peer_comparisons(ours, peer["rows"]),
                  targets=targets(ours, peer))
    result.update(variant_costs(ours) or {})
    write_json(args.out, result)
    print_report(result)
    return result


if __name__ == "__main__":
    main()
