"""Env throughput: env-steps/s of ``envs.NavEnv.step`` against JaxNav (jaxmarl), same harness.

What is timed: ``jax.jit(lax.scan)`` over ``steps`` steps of ``jax.vmap(env.step)`` on ``num_envs``
envs with uniform random actions drawn inside the scan. ``NavEnv.step`` is the full step: actuators,
collision, reward, the auto-reset (computed every step under ``vmap``, selected with ``where``) and
the observation. The whole returned ``State`` is the scan carry, and rewards and dones are summed
into it, so nothing is dead code. Each cell is compiled ahead of time (``lower().compile()``, the
compile time is reported apart), run once untimed (warm-up), then timed ``--repeats`` times; a
repeat is as many back-to-back calls of the compiled scan as fill ``--min-time`` seconds (the carry
is donated from call to call) and the reported figure is the median over repeats of
``num_envs * steps / seconds_per_call`` (min and max are in the JSON).

The peer: JaxNav from ``jaxmarl`` with one agent and 40 LiDAR beams (its observation is then 45-d,
as ours with 41 beams), every other option at jaxmarl's defaults (map 'Grid-Rand-Poly' 11 x 11,
fill 0.3; 120 range samples per beam), in the same harness: ``jax.vmap(env.step)`` (its
auto-resetting step: under ``vmap`` the ``lax.select`` between stepped and reset state runs a full
``reset`` every step) and ``jax.vmap(env.step_env)`` (no reset) to show what that reset costs.
Random actions are uniform in its action box. The ratio ours / JaxNav compares ours on scenario (b)
at 41 beams with JaxNav at 40 beams, with reset, at the same number of envs, and best against best.

Targets (reported, not asserted): >= 1,000,000 env-steps/s at 41 beams with >= 1024 envs on (b);
>= 150,000 at 360 beams (b, >= 1024 envs); >= 50 x JaxNav (best against best). The per-scenario
figures are reported against the same thresholds for information.

The peer lives in its own virtualenv so the main one stays as it is (verified: jax 0.10.2, jaxlib
0.10.2, jaxmarl 0.2.0, brax 0.14.2, flax 0.12.8; the declared ranges meet at jax >= 0.7, < 0.11,
the project's own pin: jaxmarl needs jax >= 0.4.25, gymnax < 0.12, chex >= 0.7)::

    python3 -m venv /work/venv-bench
    /work/venv-bench/bin/pip install -e /work/main jaxmarl     # = pip install -e "/work/main[bench]"
    /work/venv-bench/bin/python benchmarks/env_throughput.py            # full grid, ~30 min on 2 cores
    /work/venv-bench/bin/python benchmarks/env_throughput.py --quick    # tiny grid, ~1 min

Run with an interpreter that lacks jaxmarl (or where it fails), the peer is reported as
unavailable with the reason in the table and the JSON; the run does not fail. Subsets:
``--envs 1024,4096 --beams 41 --scenarios b,f --steps 50``; ``--no-peer`` skips JaxNav.
Output: a table on stdout, JSON at ``benchmarks/results/env_throughput.json`` (``--out``).

Other load on the machine lowers every figure: each cell records the cores that other processes
kept busy while it was timed (``other_cores_busy``, from /proc/stat less this process's CPU time),
the CPU seconds this process got per wall second (``cpu_share``; about 1 where XLA runs the step on
one thread) and the load average; cells where others kept > 0.25 core busy are marked '~'.
``--merge`` re-measures a subset into an existing JSON (the other cells are kept; a re-measured
cell replaces the old one unless only the old one was free of other load), e.g.
``--scenarios f --merge`` after a run that other processes disturbed; ``--report`` reprints one.
"""
from __future__ import annotations

import argparse
from _common import int_list  # benchmarks/ is on sys.path when run as a script
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
import traceback
import warnings
from datetime import datetime, timezone
from pathlib import Path

import jax
import jax.numpy as jnp

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from a checkout without an editable install
    sys.path.insert(0, str(ROOT))

DEFAULT_OUT = ROOT / "benchmarks" / "results" / "env_throughput.json"
FULL = dict(envs=(1, 64, 256, 1024, 4096, 16384), beams=(41, 360), scenarios="abcdef",
            steps=100, repeats=5, min_time=0.3, peer_envs=(1, 64, 256, 1024, 4096), peer_steps=20)
QUICK = dict(envs=(256, 1024), beams=(41,), scenarios="b", steps=20, repeats=3, min_time=0.05,
             peer_envs=(256,), peer_steps=10)
PEER_BEAMS = 40
TARGET_STEPS_41 = 1_000_000
TARGET_STEPS_360 = 150_000
TARGET_RATIO = 50.0
TARGET_MIN_ENVS = 1024
INSTALL_HINT = ('python3 -m venv /work/venv-bench && /work/venv-bench/bin/pip install -e /work/main '
                'jaxmarl, then run this script with /work/venv-bench/bin/python')


# ------------------------------------------------------------------------------------ harness
def time_scan(body, carry, num_envs: int, steps: int, repeats: int, min_time: float) -> dict:
    """Compile ``lax.scan(body)`` over ``steps`` steps, warm it up, and time it.

    ``body(carry) -> carry`` is one vectorised step of ``num_envs`` envs; the carry's last entry is
    ``(reward_sum, done_count)``, each (num_envs,)."""
    def chunk(c):
        return jax.lax.scan(lambda c, _: (body(c), None), c, None, length=steps)[0]

    t0 = time.perf_counter()
    compiled = jax.jit(chunk, donate_argnums=0).lower(carry).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    carry = jax.block_until_ready(compiled(carry))
    warm_s = time.perf_counter() - t0
    calls = max(1, math.ceil(min_time / max(warm_s, 1e-6)))
    per_call = []
    load_before, cpu0, wall0 = os.getloadavg()[0], time.process_time(), time.perf_counter()
    busy0 = busy_cpu_seconds()
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            carry = compiled(carry)
        jax.block_until_ready(carry)
        per_call.append((time.perf_counter() - t0) / calls)
    # cpu_share: this process's CPU seconds per wall second while timed (the cores it used).
    # other: the cores that OTHER processes kept busy meanwhile (the machine's busy time less
    # ours); a low cpu_share alone is not contention, XLA runs some ops on one thread.
    cpu_s, wall_s = time.process_time() - cpu0, time.perf_counter() - wall0
    busy1 = busy_cpu_seconds()
    cpu_share = cpu_s / wall_s
    other = None if busy0 is None or busy1 is None else max(0.0, (busy1 - busy0 - cpu_s) / wall_s)
    rates = sorted(num_envs * steps / t for t in per_call)
    total_steps = num_envs * steps * (1 + calls * repeats)
    dones = float(jnp.sum(carry[-1][1]))
    return dict(steps_per_s=statistics.median(rates), steps_per_s_min=rates[0],
                steps_per_s_max=rates[-1], seconds_per_call=statistics.median(per_call),
                calls_per_repeat=calls, compile_s=compile_s, warmup_s=warm_s,
                steps_per_cpu_s=num_envs * steps * calls * repeats / max(cpu_s, 1e-9),
                cpu_share=cpu_share, other_cores_busy=other,
                loadavg_1min=(load_before, os.getloadavg()[0]),
                episodes_done=dones, mean_episode_steps=total_steps / dones if dones else None)


def busy_cpu_seconds() -> float | None:
    """CPU seconds all processes have spent busy since boot (Linux /proc/stat), or None."""
    try:
        with open("/proc/stat") as f:
            fields = [int(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)  # idle + iowait
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def zero_stats(n: int):
    return jnp.zeros(n, jnp.float32), jnp.zeros(n, jnp.float32)


def add_stats(stats, reward, done):
    return stats[0] + jnp.asarray(reward, jnp.float32), stats[1] + jnp.asarray(done, jnp.float32)


# ------------------------------------------------------------------------------------ ours
def bench_ours(scenario: str, beams: int, num_envs: int, args) -> dict:
    import envs

    env = envs.make(scenario, obs_beams=beams, observation=args.observation, reward=args.reward)
    keys = jax.random.split(jax.random.key(args.seed), num_envs)
    state = jax.jit(jax.vmap(env.reset))(keys)
    step = jax.vmap(env.step)

    def body(carry):
        state, key, stats = carry
        key, k_act = jax.random.split(key)
        action = jax.random.uniform(k_act, (num_envs, env.action_size), jnp.float32, -1.0, 1.0)
        state = step(state, action)
        return state, key, add_stats(stats, state.reward, state.done)

    carry = (state, jax.random.key(args.seed + 1), zero_stats(num_envs))
    out = time_scan(body, carry, num_envs, args.steps, args.repeats, args.min_time)
    out.update(observation_size=env.observation_size)
    return out


# ------------------------------------------------------------------------------------ JaxNav
def load_peer():
    """(JaxNav class, jaxmarl version, None) or (None, None, reason)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import jaxmarl
            from jaxmarl.environments.jaxnav import JaxNav
    except Exception as exc:  # ImportError, or a jaxmarl that breaks on this jax at import time
        return None, None, (f"jaxmarl not importable with jax {jax.__version__} in {sys.executable}: "
                            f"{type(exc).__name__}: {exc}. Install: {INSTALL_HINT}")
    return JaxNav, getattr(jaxmarl, "__version__", "unknown"), None


def bench_peer(JaxNav, num_envs: int, reset: bool, args) -> dict:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # its map-range and scatter-dtype warnings, at trace time
        return _bench_peer(JaxNav, num_envs, reset, args)


def _bench_peer(JaxNav, num_envs: int, reset: bool, args) -> dict:
    env = JaxNav(num_agents=1, lidar_num_beams=PEER_BEAMS)
    agent = env.agents[0]
    space = env.action_spaces[agent]
    low, high = jnp.asarray(space.low, jnp.float32), jnp.asarray(space.high, jnp.float32)
    obs, state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(args.seed), num_envs))
    step = jax.vmap(env.step if reset else env.step_env)

    def body(carry):
        obs, state, key, stats = carry
        key, k_act, k_step = jax.random.split(key, 3)
        u = jax.random.uniform(k_act, (num_envs, 2), jnp.float32)
        actions = {agent: low + (high - low) * u}
        obs, state, reward, done, _ = step(jax.random.split(k_step, num_envs), state, actions)
        return obs, state, key, add_stats(stats, reward[agent], done["__all__"])

    carry = (obs, state, jax.random.key(args.seed + 1), zero_stats(num_envs))
    out = time_scan(body, carry, num_envs, args.peer_steps, args.repeats, args.min_time)
    out.update(observation_size=int(obs[agent].shape[-1]))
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


CONTENDED_CORES = 0.25


def contended(row: dict, cpu_count: int | None = None) -> bool:
    """True where other processes kept more than a quarter of a core busy while the cell was
    timed (``other_cores_busy``; rows from before that field: ``cpu_share`` under 3/4 of the
    cores, which can also mean XLA ran single-threaded)."""
    other = row.get("other_cores_busy")
    if other is not None:
        return other > CONTENDED_CORES
    share = row.get("cpu_share")
    return share is not None and share < 0.75 * (cpu_count or 1)


def cell(row: dict | None, cpu_count: int | None, key: str = "steps_per_s") -> str:
    if row is None:
        return "-"
    if "error" in row:
        return "error"
    return fmt_rate(row[key]) + ("~" if contended(row, cpu_count) else "")


def rate_of(rows, **match):
    for r in rows:
        if all(r.get(k) == v for k, v in match.items()) and "steps_per_s" in r:
            return r["steps_per_s"]
    return None


def comparisons(ours: list, peer: dict) -> list:
    rows = []
    peer_rows = peer.get("rows", [])
    for n in sorted({r["num_envs"] for r in ours} | {r["num_envs"] for r in peer_rows}):
        o = rate_of(ours, scenario="b", obs_beams=41, num_envs=n)
        pr = rate_of(peer_rows, num_envs=n, reset=True)
        pn = rate_of(peer_rows, num_envs=n, reset=False)
        if o is None and pr is None and pn is None:
            continue
        rows.append(dict(num_envs=n, ours_b_41=o, jaxnav_40_reset=pr, jaxnav_40_no_reset=pn,
                         ratio_vs_reset=o / pr if o and pr else None,
                         ratio_vs_no_reset=o / pn if o and pn else None))
    return rows


def best(rows, **match):
    """(rate, num_envs) of the fastest row matching ``match`` (num_envs >= min_envs if given)."""
    min_envs = match.pop("min_envs", 0)
    cands = [(r["steps_per_s"], r["num_envs"]) for r in rows if "steps_per_s" in r
             and r["num_envs"] >= min_envs and all(r.get(k) == v for k, v in match.items())]
    return max(cands) if cands else (None, None)


def targets(ours: list, peer: dict) -> list:
    out = []

    def add(name, threshold, measured, at, official, note=""):
        out.append(dict(target=name, threshold=threshold, measured=measured, at_num_envs=at,
                        met=None if measured is None else measured >= threshold,
                        official=official, note=note))

    for beams, thr in ((41, TARGET_STEPS_41), (360, TARGET_STEPS_360)):
        for sc in sorted({r["scenario"] for r in ours}, key=lambda s: (s != "b", s)):
            rate, n = best(ours, scenario=sc, obs_beams=beams, min_envs=TARGET_MIN_ENVS)
            worst = [r["steps_per_s"] for r in ours if r["scenario"] == sc and r["obs_beams"] == beams
                     and r["num_envs"] >= TARGET_MIN_ENVS and "steps_per_s" in r]
            note = f"worst at >= {TARGET_MIN_ENVS} envs: {fmt_rate(min(worst))}" if worst else \
                f"not measured (needs >= {TARGET_MIN_ENVS} envs at {beams} beams)"
            add(f"ours ({sc}) {beams} beams, >= {TARGET_MIN_ENVS} envs", thr, rate, n, sc == "b", note)
    o, on = best(ours, scenario="b", obs_beams=41)
    p, pn = best(peer.get("rows", []), reset=True)
    ratio = o / p if o and p else None
    note = (f"ours (b) 41 beams best {fmt_rate(o)} at {on} envs / JaxNav 40 beams with reset best "
            f"{fmt_rate(p)} at {pn} envs") if ratio else \
        ("JaxNav unavailable: " + str(peer.get("reason")) if not peer.get("available")
         else "not measured (needs ours (b) 41 beams and JaxNav with reset)")
    add("ours / JaxNav, best vs best", TARGET_RATIO, ratio, None, True, note)
    return out


def print_report(result: dict) -> None:
    ours, peer = result["ours"], result["peer"]
    meta = result["meta"]
    print()
    def joined(rows, key, default):
        vals = sorted({r.get(key, default) for r in rows})
        return "/".join(str(v) for v in vals) if vals else str(default)

    repeats = joined(ours + peer.get("rows", []), "repeats", meta["repeats"])
    merged = f"; merged from {len(meta['merged_from']) + 1} runs" if meta.get("merged_from") else ""
    print(f"env throughput, env-steps/s, median of {repeats} repeats, compile excluded; jax "
          f"{meta['jax']} on {meta['device']} ({meta['cpu_count']} CPUs){merged}")
    print(f"ours: envs.NavEnv.step (auto-reset, obs '{meta['observation']}', reward "
          f"'{meta['reward']}'), {joined(ours, 'steps', meta['steps'])} steps per scan; '~': other "
          f"processes kept > {CONTENDED_CORES} core busy while the cell was timed (a lower bound)")
    env_cols = sorted({r["num_envs"] for r in ours})
    head = "scenario beams | " + " ".join(f"{n:>8}" for n in env_cols)
    print(head)
    print("-" * len(head))
    for sc in sorted({r["scenario"] for r in ours}):
        for beams in sorted({r["obs_beams"] for r in ours}):
            cells = []
            for n in env_cols:
                row = next((r for r in ours if (r["scenario"], r["obs_beams"], r["num_envs"])
                            == (sc, beams, n)), None)
                cells.append(cell(row, meta["cpu_count"]))
            print(f"{sc:>8} {beams:>5} | " + " ".join(f"{c:>8}" for c in cells))
    if any(r.get("cpu_share") is not None for r in ours):
        print("env-steps per CPU-second of this process (less sensitive to other load; the "
              "wall-clock rate is at most this x the cores XLA used)")
        print(head)
        print("-" * len(head))
        for sc in sorted({r["scenario"] for r in ours}):
            for beams in sorted({r["obs_beams"] for r in ours}):
                cells = []
                for n in env_cols:
                    row = next((r for r in ours if (r["scenario"], r["obs_beams"], r["num_envs"])
                                == (sc, beams, n) and "steps_per_cpu_s" in r), None)
                    cells.append("-" if row is None else fmt_rate(row["steps_per_cpu_s"]))
                print(f"{sc:>8} {beams:>5} | " + " ".join(f"{c:>8}" for c in cells))
    for r in ours:
        if "error" in r:
            print(f"  error ({r['scenario']}, {r['obs_beams']} beams, {r['num_envs']} envs): {r['error']}")

    print()
    if not peer["available"]:
        print(f"peer JaxNav: unavailable: {peer['reason']}")
    else:
        print(f"peer JaxNav (jaxmarl {peer['jaxmarl']}), {PEER_BEAMS} beams, 1 agent, "
              f"{joined(peer['rows'], 'steps', meta['peer_steps'])} steps per scan")
        pcols = sorted({r["num_envs"] for r in peer["rows"]})
        head = "mode          | " + " ".join(f"{n:>8}" for n in pcols)
        print(head)
        print("-" * len(head))
        for reset, label in ((True, "step (reset)"), (False, "step_env")):
            cells = []
            for n in pcols:
                row = next((r for r in peer["rows"] if (r["num_envs"], r["reset"]) == (n, reset)), None)
                cells.append(cell(row, meta["cpu_count"]))
            print(f"{label:<13} | " + " ".join(f"{c:>8}" for c in cells))
        for r in peer["rows"]:
            if "error" in r:
                print(f"  error (reset={r['reset']}, {r['num_envs']} envs): {r['error']}")

    if result["comparison"]:
        print()
        print("ours (b) 41 beams vs JaxNav 40 beams, same num_envs")
        head = (f"{'envs':>6} | {'ours b/41':>9} {'JaxNav':>8} {'ratio':>7} | "
                f"{'JaxNav no-reset':>15} {'ratio':>7}")
        print(head)
        print("-" * len(head))
        for c in result["comparison"]:
            r1 = f"{c['ratio_vs_reset']:.0f}x" if c["ratio_vs_reset"] else "-"
            r2 = f"{c['ratio_vs_no_reset']:.0f}x" if c["ratio_vs_no_reset"] else "-"
            print(f"{c['num_envs']:>6} | {fmt_rate(c['ours_b_41']):>9} "
                  f"{fmt_rate(c['jaxnav_40_reset']):>8} {r1:>7} | "
                  f"{fmt_rate(c['jaxnav_40_no_reset']):>15} {r2:>7}")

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
    timed = [r for r in ours + peer.get("rows", []) if "steps_per_s" in r]
    if timed:
        bad = sum(contended(r, meta["cpu_count"]) for r in timed)
        loads = [r["loadavg_1min"][0] for r in timed if "loadavg_1min" in r]
        print(f"{bad} of {len(timed)} cells timed while other processes used the CPUs ('~': lower "
              f"bounds); 1-min load average median {statistics.median(loads):.1f}, max "
              f"{max(loads):.1f} on {meta['cpu_count']} CPUs" if loads else "")
    print(f"wall time {meta['wall_s']:.0f} s; JSON: {meta['out']}")


# ------------------------------------------------------------------------------------ main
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
    p.add_argument("--observation", default="raw", help="env observation mode (raw, biom)")
    p.add_argument("--reward", default="plain", help="env reward mode (plain, ibrm, potential)")
    p.add_argument("--no-peer", action="store_true", help="skip JaxNav")
    p.add_argument("--peer-only", action="store_true", help="only JaxNav (with --merge: keep ours)")
    p.add_argument("--peer-envs", type=int_list, help=f"JaxNav num_envs list, default {FULL['peer_envs']}")
    p.add_argument("--peer-steps", type=int, help=f"JaxNav scan length, default {FULL['peer_steps']}")
    p.add_argument("--peer-modes", default="reset,noreset",
                   help="JaxNav steps to time: 'reset' (env.step), 'noreset' (env.step_env)")
    p.add_argument("--report", action="store_true", help="only print the tables of an existing --out file")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"JSON path, default {DEFAULT_OUT}")
    p.add_argument("--merge", action="store_true",
                   help="keep the cells of an existing --out file that this run does not measure "
                        "(e.g. to re-measure cells that other load disturbed)")
    args = p.parse_args(argv)
    base = QUICK if args.quick else FULL
    for name in ("envs", "beams", "steps", "repeats", "min_time", "peer_envs", "peer_steps"):
        if getattr(args, name) is None:
            setattr(args, name, base[name])
    scen = args.scenarios if args.scenarios is not None else base["scenarios"]
    args.scenarios = () if args.peer_only else tuple(s for s in scen.replace(",", "") if not s.isspace())
    modes = tuple(m.strip() for m in args.peer_modes.split(",") if m.strip())
    if not modes or set(modes) - {"reset", "noreset"}:
        p.error(f"--peer-modes {args.peer_modes!r}: use reset, noreset or both")
    args.peer_modes = modes
    if args.steps < 1 or args.peer_steps < 1 or args.repeats < 1 or args.min_time < 0:
        p.error("--steps, --peer-steps and --repeats must be >= 1, --min-time >= 0")
    from envs import SCENARIOS
    bad = sorted(set(args.scenarios) - set(SCENARIOS))
    if bad:
        p.error(f"unknown scenario(s) {bad}; allowed: {', '.join(SCENARIOS)}")
    return args


def merge_rows(old_rows: list, new_rows: list, key, defaults: dict, date: str) -> list:
    """Cells of both; where both measured a cell the new one wins unless it was timed under other
    load and the old one was not (or the new one failed and the old one did not)."""
    def bad(r):
        return ("error" in r, contended(r, os.cpu_count()))

    merged = {key(r): dict({k: r.get(k, v) for k, v in defaults.items()}, **r) for r in old_rows}
    for r in new_rows:
        r = dict(r, run=date)
        k = key(r)
        if k not in merged or bad(r) <= bad(merged[k]):
            merged[k] = r
    return list(merged.values())


def merge_previous(old: dict, ours: list, peer: dict, meta: dict):
    """This run's rows merged into ``old``'s (a result of this script), see ``merge_rows``;
    ``meta['merged_from']`` lists the earlier runs."""
    def key_ours(r):
        return r["scenario"], r["obs_beams"], r["num_envs"]

    def key_peer(r):
        return r["num_envs"], r["reset"]

    stamp = {k: old["meta"].get(k) for k in ("date", "command", "steps", "repeats", "peer_steps")}
    ours = merge_rows(old.get("ours", []), ours, key_ours,
                      dict(run=stamp["date"], steps=stamp["steps"], repeats=stamp["repeats"]),
                      meta["date"])
    old_peer = old.get("peer", {})
    if old_peer.get("available") and (peer.get("available") or not peer.get("rows")):
        rows = merge_rows(old_peer["rows"], peer.get("rows", []), key_peer,
                          dict(run=stamp["date"], steps=stamp["peer_steps"],
                               repeats=stamp["repeats"]), meta["date"])
        peer = dict(old_peer, **{k: v for k, v in peer.items() if k != "rows" and
                                 (peer.get("available") or k not in ("available", "reason"))},
                    rows=rows)
    meta = dict(meta, merged_from=old["meta"].get("merged_from", []) + [stamp])
    return ours, peer, meta


def git_commit() -> str | None:
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                              text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "envs"], cwd=ROOT,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return (head + ("+dirty envs/" if dirty else "")) or None
    except Exception:
        return None


def progress(row: dict) -> str:
    others = "?" if row["other_cores_busy"] is None else f"{row['other_cores_busy']:.2f}"
    return (f"{fmt_rate(row['steps_per_s']):>8} env-steps/s (min {fmt_rate(row['steps_per_s_min'])}, "
            f"max {fmt_rate(row['steps_per_s_max'])}; compile {row['compile_s']:.1f} s; "
            f"{row['calls_per_repeat']} calls/repeat; {fmt_rate(row['steps_per_cpu_s'])} per "
            f"CPU-s, cpu share {row['cpu_share']:.2f}, others busy {others} cores, "
            f"load {row['loadavg_1min'][0]:.1f})")


def error_text(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"[:300]


def main(argv=None) -> dict:
    args = parse_args(argv)
    if args.report:
        result = json.loads(args.out.read_text())
        result["meta"]["out"] = str(args.out)
        print_report(result)
        return result
    t_start = time.perf_counter()
    import jaxlib
    dev = jax.devices()[0]
    meta = dict(
        date=datetime.now(timezone.utc).isoformat(timespec="seconds"),
        command=" ".join([Path(sys.executable).as_posix(), *sys.argv]),
        python=platform.python_version(), jax=jax.__version__, jaxlib=jaxlib.__version__,
        backend=jax.default_backend(), device=f"{dev.platform}:{getattr(dev, 'device_kind', '')}",
        cpu_count=os.cpu_count(), machine=platform.machine(), git=git_commit(),
        steps=args.steps, repeats=args.repeats, min_time=args.min_time, seed=args.seed,
        observation=args.observation, reward=args.reward, peer_steps=args.peer_steps,
        out=str(args.out), loadavg_start=os.getloadavg(),
        timing=("jit(lax.scan) of vmap(step) with uniform random actions; AOT compile excluded; one "
                "warm-up call; median over repeats of num_envs*steps/seconds_per_call"))

    ours = []
    for sc in args.scenarios:
        for beams in args.beams:
            for n in args.envs:
                row = dict(scenario=sc, obs_beams=beams, num_envs=n, steps=args.steps,
                           repeats=args.repeats)
                try:
                    row.update(bench_ours(sc, beams, n, args))
                    msg = progress(row)
                except Exception as exc:  # OOM or a bad option: record it, keep going
                    row["error"] = error_text(exc)
                    msg = "error: " + row["error"]
                    traceback.print_exc()
                ours.append(row)
                print(f"ours   ({sc}) {beams:>3} beams {n:>6} envs: {msg}", flush=True)

    peer = dict(name="JaxNav (jaxmarl)", beams=PEER_BEAMS, num_agents=1,
                settings="jaxmarl defaults otherwise: map Grid-Rand-Poly 11x11 fill 0.3, "
                         "lidar_range_resolution 0.05, lidar_max_range 6.0, dt 0.1, max_steps 500")
    if args.no_peer:
        peer.update(available=False, reason="skipped (--no-peer)", rows=[])
    else:
        JaxNav, version, reason = load_peer()
        peer.update(available=JaxNav is not None, reason=reason, jaxmarl=version, rows=[])
        if JaxNav is not None:
            for reset in (m == "reset" for m in args.peer_modes):
                for n in args.peer_envs:
                    row = dict(num_envs=n, reset=reset, steps=args.peer_steps, repeats=args.repeats)
                    try:
                        row.update(bench_peer(JaxNav, n, reset, args))
                        msg = progress(row)
                    except Exception as exc:
                        row["error"] = error_text(exc)
                        msg = "error: " + row["error"]
                        traceback.print_exc()
                    peer["rows"].append(row)
                    label = "step    " if reset else "step_env"
                    print(f"JaxNav {label} {PEER_BEAMS} beams {n:>6} envs: {msg}", flush=True)
            if peer["rows"] and all("error" in r for r in peer["rows"]):
                peer.update(available=False, reason=f"every JaxNav run failed with jax "
                            f"{jax.__version__} / jaxmarl {version}: {peer['rows'][0]['error']}")

    meta["wall_s"] = time.perf_counter() - t_start
    meta["loadavg_end"] = os.getloadavg()
    if args.merge and args.out.exists():
        ours, peer, meta = merge_previous(json.loads(args.out.read_text()), ours, peer, meta)
    result = dict(meta=meta, ours=ours, peer=peer, comparison=comparisons(ours, peer),
                  targets=targets(ours, peer))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print_report(result)
    return result


if __name__ == "__main__":
    main()
