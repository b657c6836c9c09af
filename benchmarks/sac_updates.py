"""SAC update throughput: gradient updates/s of ``lt_sac.sac.sac_update`` against the matmul
roofline and against brax's SAC (``benchmarks/brax_sac.py``), whole training iterations of both,
and the cost of one replay insert into a full buffer.

All in one process and one run; the roofline and update cells are interleaved, and so are the
insert cells (``harness.run_interleaved``). What each cell times, the FLOP count of one update and
the targets: ``benchmarks/README.md``.

    python benchmarks/sac_updates.py            # full, ~15 min on 2 busy cores
    python benchmarks/sac_updates.py --quick    # smoke (64 wide only), ~3 min

``--no-brax`` skips the brax cells, ``--no-train-loop`` the train-loop cells, ``--report JSON``
re-prints a saved result. The tables show the median repeat and the fastest ("best"). Output: a
table on stdout, JSON at ``benchmarks/results/sac_updates.json`` (``--out``).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
import traceback
from pathlib import Path

import jax
import jax.numpy as jnp

from harness import ROOT, Cell, comparisons, compile_ahead, fresh, int_list, run_interleaved, \
    run_meta, write_json
from lt_sac import make_config, make_trainer
from lt_sac.replay import ReplayBuffer, replay_insert, replay_sample
from lt_sac.sac import gaussian_agent, sac_init, sac_update

try:  # brax is a dependency, but its SAC needs optax (the test extra): without it, no brax cells
    import brax
    import brax_sac
except ImportError as exc:
    brax_sac, BRAX_MISSING = None, f"{type(exc).__name__}: {exc}"
else:
    BRAX_MISSING = None

DEFAULT_OUT = ROOT / "benchmarks" / "results" / "sac_updates.json"
OBS, ACT = 45, 2
FULL = dict(hidden=(256, 64), batch=256, updates=(200, 500), repeats=5, min_time=1.0,
            matmul_sizes=(1024, 2048), buffer_sizes=(100_000, 1_000_000), inserts=(2000, 20),
            insert_batch=16, loop_iterations=500, sample_buffer=100_000,
            loop_full_capacity=100_000)
QUICK = dict(hidden=(64,), batch=256, updates=(50,), repeats=2, min_time=0.1,
             matmul_sizes=(1024,), buffer_sizes=(10_000, 100_000), inserts=(200, 10),
             insert_batch=16, loop_iterations=40, sample_buffer=10_000,
             loop_full_capacity=10_000)
TARGET_ROOFLINE = 0.80
TARGET_VS_BRAX = 1.3
TARGET_INSERT_RATIO = 1.5


# ------------------------------------------------------------------------------------ FLOPs
def update_flops(obs: int, act: int, hidden: tuple, batch: int) -> dict:
    """Analytic matmul FLOPs of one ``sac_update`` (the count: ``benchmarks/README.md``)."""
    def dense(sizes):
        return sum(2 * a * b for a, b in zip(sizes[:-1], sizes[1:]))

    f_pi = dense((obs, *hidden, 2 * act))
    f_q = dense((obs + act, *hidden, 1))
    l_pi, l_q = 2 * obs * hidden[0], 2 * (obs + act) * hidden[0]
    per_sample = 4 * f_pi + 12 * f_q - l_pi - 2 * l_q
    return dict(per_update=per_sample * batch, per_sample=per_sample, actor_forward=f_pi,
                critic_forward=f_q)


# ------------------------------------------------------------------------------------ roofline
def matmul_cell(n: int) -> Cell:
    ka, kb = jax.random.split(jax.random.key(n))
    a = jax.random.normal(ka, (n, n), jnp.float32)
    b = jax.random.normal(kb, (n, n), jnp.float32)
    # carry = (a, b): each call computes a @ b and feeds a scaled copy back as `a`, so XLA
    # cannot skip a call and the values stay bounded.
    def step(carry):
        a, b = carry
        c = a @ b
        return c * (1.0 / jnp.sqrt(jnp.float32(n))), b
    call, cs = compile_ahead(step, (a, b))
    return Cell(f"matmul {n}", call, (a, b), 1, cs, kind="matmul", n=n, flops=2 * n ** 3)


# ------------------------------------------------------------------------------------ ours
def random_transitions(key, n: int) -> dict:
    """``n`` random transitions (obs ``OBS``, action ``ACT``; 1% terminated) as a dict of arrays."""
    k = jax.random.split(key, 5)
    return {"obs": jax.random.normal(k[0], (n, OBS)),
            "action": jax.random.uniform(k[1], (n, ACT), minval=-1, maxval=1),
            "reward": jax.random.normal(k[2], (n,)),
            "next_obs": jax.random.normal(k[3], (n, OBS)),
            "terminated": (jax.random.uniform(k[4], (n,)) < 0.01).astype(jnp.float32),
            "truncated": jnp.zeros((n,), jnp.float32)}


def buffer_data(capacity: int, seed: int) -> dict:
    """The content of a full buffer, the same on both sides for one ``seed``."""
    return jax.jit(random_transitions, static_argnums=1)(jax.random.key(seed), capacity)


def insert_batches(inserts: int, n: int) -> dict:
    """``inserts`` batches of ``n`` random transitions (leading axes: insert, transition)."""
    return jax.jit(lambda k: jax.vmap(lambda kk: random_transitions(kk, n))(
        jax.random.split(k, inserts)))(jax.random.key(5))


def full_ours_buffer(data: dict) -> ReplayBuffer:
    capacity = data["obs"].shape[0]
    return ReplayBuffer(data, jnp.zeros((), jnp.int32), jnp.asarray(capacity, jnp.int32))


def ours_update_cell(hidden: tuple, batch: int, updates: int, data: dict) -> Cell:
    """``updates`` scanned iterations of what ``lt_sac.trainer``'s inner ``update`` does (split the
    key, ``replay_sample``, ``sac_update``; diagnostics averaged) from a full buffer of ``data``."""
    hyper = make_config("fast").hyper()
    agent = gaussian_agent(OBS, ACT, hidden)
    params, opt = sac_init(jax.random.key(0), agent, OBS, ACT, hidden, hyper)
    buffer = full_ours_buffer(data)

    def loop(carry, buffer, hyper):  # lt_sac.trainer's inner `update` scan, verbatim in effect
        params, opt, key = carry
        key, k_upd = jax.random.split(key)

        def update(c, k):
            params, opt = c
            k_batch, k_loss = jax.random.split(k)
            b = replay_sample(buffer, k_batch, batch)
            params, opt, diag = sac_update(params, opt, b, k_loss, hyper, agent,
                                           max_grad_norm=None)
            return (params, opt), diag

        (params, opt), diag = jax.lax.scan(update, (params, opt), jax.random.split(k_upd, updates))
        return (params, opt, key), {k: jnp.mean(v) for k, v in diag.items()}

    carry = fresh((params, opt, jax.random.key(2)))
    c, cs = compile_ahead(loop, carry, buffer, hyper)
    # XLA's count for one update (all ops), as a check of the analytic count.
    one = jax.jit(lambda p, o, b, k: sac_update(p, o, b, k, hyper, agent))
    b0 = jax.tree_util.tree_map(lambda d: d[:batch], buffer.data)
    return Cell(f"ours {hidden[0]}x{len(hidden)}", lambda cr: c(cr, buffer, hyper)[0], carry,
                updates, cs, kind="update", impl="ours", hidden=list(hidden), batch=batch,
                buffer_capacity=data["obs"].shape[0],
                xla_flops_per_update=xla_flops(one, params, opt, b0, jax.random.key(3)))


def xla_flops(fn, *args) -> float | None:
    """XLA's ``cost_analysis()`` FLOPs of ``fn`` compiled for ``args`` (None where unavailable)."""
    try:
        ca = fn.lower(*args).compile().cost_analysis()
        ca = ca[0] if isinstance(ca, (list, tuple)) else ca
        return float(ca.get("flops")) if ca and "flops" in ca else None
    except Exception:  # cost analysis is optional per backend; the analytic count stands alone
        return None


def ours_train_loop_cell(hidden: tuple, iterations: int, capacity: int = 100_000,
                         prefill: int = 2_000) -> Cell:
    """``make_trainer(fast, scenario a).chunk`` of ``iterations`` iterations (16 envs, one update
    each), the train state donated, after a ``prefill`` of random steps."""
    cfg = make_config("fast", hidden=tuple(hidden), chunk_iterations=iterations,
                      buffer_size=capacity, num_envs=16, learning_starts=prefill,
                      total_steps=max(200_000, prefill))
    trainer = make_trainer(cfg)
    hyper = cfg.hyper()
    state = jax.block_until_ready(jax.jit(trainer.init)(jax.random.key(0), hyper))
    chunk, cs = compile_ahead(trainer.chunk, state, hyper)
    prefilled = cfg.prefill_iterations * 16
    return Cell(f"ours train loop {hidden[0]}x2", lambda s: chunk(s, hyper)[0], state, iterations,
                cs, impl="ours", hidden=list(hidden), num_envs=16, iterations_per_call=iterations,
                buffer_capacity=capacity, prefill_env_steps=prefilled,
                buffer="full" if prefilled >= capacity else "filling",
                note="make_trainer(fast, scenario a).chunk: env step + insert + sample + update")


def ours_insert_cell(data: dict, inserts: dict) -> Cell:
    """``replay_insert`` of each batch of ``inserts`` into a buffer kept full of ``data``."""
    buf = full_ours_buffer(data)
    count, n = inserts["obs"].shape[:2]
    capacity = data["obs"].shape[0]

    def loop(buf, xs):
        return jax.lax.scan(lambda b, x: (replay_insert(b, x), None), buf, xs)[0]

    c, cs = compile_ahead(loop, buf, inserts)
    return Cell(f"ours insert {capacity}", lambda b: c(b, inserts), buf, count, cs, kind="insert",
                impl="ours", capacity=capacity, batch=n,
                buffer_mb=sum(x.nbytes for x in jax.tree_util.tree_leaves(buf.data)) / 2 ** 20)


# ------------------------------------------------------------------------------------ run
def guarded(name: str, make, **meta) -> Cell:
    """``make()``, or a failed cell named ``name`` (with ``meta``) if it raises."""
    try:
        return make()
    except Exception as exc:  # one cell failing to build must not lose the others
        traceback.print_exc()
        return Cell.failed(name, exc, **meta)


def build(args) -> dict:
    t_start = time.perf_counter()
    meta = run_meta(quick=args.quick, repeats=args.repeats, min_time=args.min_time,
                    batch=args.batch, obs_size=OBS, action_size=ACT,
                    brax=brax.__version__ if brax_sac else f"unavailable: {BRAX_MISSING}")
    use_brax = brax_sac is not None and not args.no_brax

    # -- roofline + update loops, interleaved
    cells = [matmul_cell(n) for n in args.matmul_sizes]
    small = matmul_cell(256)
    small.name, small.meta["reference_only"] = "matmul 256", True
    cells.append(small)
    for h, u in zip(args.hidden, args.updates):
        hidden = (h, h)
        f = update_flops(OBS, ACT, hidden, args.batch)["per_update"]
        print(f"compiling update loops, hidden {h}x2 ({f / 1e6:.1f} MFLOP/update)", flush=True)
        meta_cell = dict(kind="update", hidden=list(hidden), batch=args.batch)
        cell = guarded(f"ours {h}x2", lambda: ours_update_cell(
            hidden, args.batch, u, buffer_data(args.sample_buffer, 1)), impl="ours", **meta_cell)
        cell.meta["flops_per_update"] = f
        cells.append(cell)
        if use_brax:
            cell = guarded(f"brax {h}x2", lambda: brax_sac.update_cell(
                hidden, args.batch, u, buffer_data(args.sample_buffer, 1)), impl="brax",
                **meta_cell)
            cell.meta["flops_per_update_ours"] = f
            cells.append(cell)
    run_interleaved(cells, args.repeats, args.min_time, "roofline + update loops")
    res = [c.result() for c in cells]
    del cells
    mm = [r for r in res if r["kind"] == "matmul" and "error" not in r]
    updates = [r for r in res if r["kind"] == "update"]
    roofline, roof_name, roofline_best = derive(mm, updates)

    # -- train loops, one after another ("filling": a 100 k buffer after a 2,000-step prefill,
    # never full while timed; "full": capacity --loop-full-capacity prefilled to the brim, so
    # every insert goes into a full buffer and brax rolls the whole buffer every iteration)
    loops = []
    if not args.no_train_loop:
        modes = [("filling", 100_000, 2_000), ("full", args.loop_full_capacity, args.loop_full_capacity)]
        for mode, cap, prefill in modes:
            for h in args.hidden:
                print(f"train loops {h}x2, {args.loop_iterations} iterations, buffer {mode} "
                      f"({cap:,})", flush=True)
                cell = guarded(f"ours train loop {h}x2", lambda: ours_train_loop_cell(
                    (h, h), args.loop_iterations, cap, prefill), impl="ours", hidden=[h, h])
                run_interleaved([cell], max(2, args.repeats // 2), 0.0, f"ours train loop {h}x2")
                row = cell.result()
                del cell
                if "error" not in row:
                    row.update(updates_per_s=row["rate_per_s"],
                               env_steps_per_s=16 * row["rate_per_s"],
                               seconds_per_call=row["seconds_per_op"] * row["ops_per_call"])
                loops.append(dict(row, mode=mode, buffer_capacity=cap))
                if use_brax:
                    try:
                        row = brax_sac.train_loop((h, h), args.loop_iterations, cap, prefill)
                    except Exception as exc:
                        traceback.print_exc()
                        row = Cell.failed(f"brax train loop {h}x2", exc, impl="brax",
                                          hidden=[h, h]).result()
                    loops.append(dict(row, mode=mode, buffer_capacity=cap))

    # -- inserts, interleaved
    icells = []
    for cap in args.buffer_sizes:
        print(f"compiling inserts, capacity {cap}", flush=True)
        meta_cell = dict(kind="insert", capacity=cap, batch=args.insert_batch)
        icells.append(guarded(f"ours insert {cap}", lambda: ours_insert_cell(
            buffer_data(cap, cap), insert_batches(args.inserts[0], args.insert_batch)),
            impl="ours", **meta_cell))
        if use_brax:
            icells.append(guarded(f"brax insert {cap}", lambda: brax_sac.insert_cell(
                buffer_data(cap, cap), insert_batches(args.inserts[1], args.insert_batch)),
                impl="brax", **meta_cell))
    run_interleaved(icells, args.repeats, args.min_time, "inserts")
    inserts = [c.result() for c in icells]
    del icells
    for r in inserts:
        if "error" not in r:
            r["ms_per_insert"] = 1e3 * r["seconds_per_op"]

    meta["loadavg_end"] = list(os.getloadavg())
    meta["wall_s"] = time.perf_counter() - t_start
    result = dict(meta=meta, roofline_gflops=roofline, roofline_from=roof_name,
                  roofline_gflops_best=roofline_best, matmul=mm, updates=updates,
                  train_loop=loops, inserts=inserts)
    add_ratios(result)
    return result


def derive(mm: list, updates: list) -> tuple:
    """GFLOP/s, updates/s and % of roofline from the timings, from the median repeat and (the
    ``_best`` fields) from the fastest one, which is less sensitive to other load on the CPUs."""
    for r in mm:
        r["gflops"] = r["flops"] / r["seconds_per_op"] / 1e9
        r["gflops_best"] = r["flops"] / r["seconds_per_op_min"] / 1e9
    cands = [r for r in mm if not r.get("reference_only")]
    roof = max(cands, key=lambda r: r["gflops"])
    roofline_best = max(r["gflops_best"] for r in cands)
    for r in updates:
        if "error" in r:
            continue
        f = r.get("flops_per_update", r.get("flops_per_update_ours"))
        r["updates_per_s"] = 1.0 / r["seconds_per_op"]
        r["updates_per_s_best"] = 1.0 / r["seconds_per_op_min"]
        r["ms_per_update"] = 1e3 * r["seconds_per_op"]
        r["gflops"] = f * r["updates_per_s"] / 1e9
        r["gflops_best"] = f * r["updates_per_s_best"] / 1e9
        r["pct_roofline"] = 100 * r["gflops"] / roof["gflops"]
        r["pct_roofline_best"] = 100 * r["gflops_best"] / roofline_best
    return roof["gflops"], roof["name"], roofline_best


def _get(rows, **match):
    for r in rows:
        if all(r.get(k) == v for k, v in match.items()) and "error" not in r:
            return r
    return None


def add_ratios(result: dict) -> None:
    """``result["comparisons"]``: ours / brax updates/s per update-loop and train-loop cell pair,
    refused where the two were timed under different loads (``harness.comparisons``); and
    ``result["targets"]``."""
    ups, loops = result["updates"], result["train_loop"]
    widths = sorted({r["hidden"][0] for r in ups + loops}, reverse=True)
    pairs = [(dict(what="update loop", hidden=[h, h]), _get(ups, impl="ours", hidden=[h, h]),
              _get(ups, impl="brax", hidden=[h, h])) for h in widths]
    pairs += [(dict(what=f"train loop, buffer {m}", hidden=[h, h]),
               _get(loops, impl="ours", hidden=[h, h], mode=m),
               _get(loops, impl="brax", hidden=[h, h], mode=m))
              for m in dict.fromkeys(r["mode"] for r in loops) for h in widths]
    result["comparisons"] = comparisons(pairs, "updates_per_s")
    result["targets"] = targets(result)


def targets(result: dict) -> list:
    out = []
    ups, ins = result["updates"], result["inserts"]
    for h in sorted({r["hidden"][0] for r in ups}, reverse=True):
        o = _get(ups, impl="ours", hidden=[h, h])
        b = _get(ups, impl="brax", hidden=[h, h])
        if h == 256:
            pct = o["pct_roofline"] if o else None
            out.append(dict(target="ours % of matmul roofline, hidden 256x2",
                            threshold=100 * TARGET_ROOFLINE, measured=pct,
                            measured_best=o.get("pct_roofline_best") if o else None,
                            met=None if pct is None else pct >= 100 * TARGET_ROOFLINE))
        cmp = next(c for c in result["comparisons"]
                   if c["what"] == "update loop" and c["hidden"] == [h, h])
        ratio = cmp["ratio"]
        best = o["updates_per_s_best"] / b["updates_per_s_best"] if ratio else None
        out.append(dict(target=f"ours / brax updates/s, update loop, hidden {h}x2",
                        threshold=TARGET_VS_BRAX, measured=ratio, measured_best=best,
                        met=None if ratio is None else ratio >= TARGET_VS_BRAX,
                        refused=cmp["refused"]))
    caps = sorted({r["capacity"] for r in ins})
    if len(caps) >= 2:
        lo, hi = _get(ins, impl="ours", capacity=caps[0]), _get(ins, impl="ours", capacity=caps[-1])
        ratio = hi["seconds_per_op"] / lo["seconds_per_op"] if lo and hi else None
        best = hi["seconds_per_op_min"] / lo["seconds_per_op_min"] if lo and hi else None
        out.append(dict(target=f"ours full-buffer insert, {caps[-1]:,} / {caps[0]:,} cost",
                        threshold=TARGET_INSERT_RATIO, measured=ratio, measured_best=best,
                        direction="<=", met=None if ratio is None else ratio <= TARGET_INSERT_RATIO))
    return out


# ------------------------------------------------------------------------------------ report
def print_report(result: dict) -> None:
    m = result["meta"]
    print()
    print(f"SAC update throughput; jax {m['jax']}, brax {m['brax']} on {m['device']} "
          f"({m['cpu_count']} CPUs, {m['processor']}); median of {m['repeats']} interleaved repeats, "
          f"compile excluded")
    print()
    print("matmul roofline (float32, jit(a @ b))")
    for r in result["matmul"]:
        tag = " <- roofline" if r["name"] == result["roofline_from"] else (
            " (update's layer shape, reference)" if r.get("reference_only") else "")
        print(f"  n = {r['n']:>5}: {r['gflops']:6.1f} GFLOP/s median, {r['gflops_best']:6.1f} best "
              f"({1e3 * r['seconds_per_op']:.2f} ms){tag}")
    print()
    print(f"update loop (replay sample + one SAC update, scanned), batch {m['batch']}, obs {OBS}, "
          f"action {ACT}")
    head = (f"{'impl':<5} {'hidden':>7} | {'updates/s':>9} {'ms/upd':>7} {'MFLOP':>7} {'XLA MFLOP':>9} "
            f"{'GFLOP/s':>8} {'%roof':>6} | {'best u/s':>8} {'%roof':>6} | {'cpu':>4} {'load':>9} "
            f"{'compile':>7}")
    print(head)
    print("-" * len(head))
    for r in result["updates"]:
        hid = f"{r['hidden'][0]}x{len(r['hidden'])}"
        if "error" in r:
            print(f"{r['impl']:<5} {hid:>7} | error: {r['error']}")
            continue
        f = r.get("flops_per_update", r.get("flops_per_update_ours"))
        xla = r.get("xla_flops_per_update")
        print(f"{r['impl']:<5} {hid:>7} | {r['updates_per_s']:9.1f} {r['ms_per_update']:7.2f} "
              f"{f / 1e6:7.1f} {(xla / 1e6 if xla else float('nan')):9.1f} {r['gflops']:8.1f} "
              f"{r['pct_roofline']:5.1f}% | {r['updates_per_s_best']:8.1f} {r['pct_roofline_best']:5.1f}% | "
              f"{r['cpu_share']:4.2f} "
              f"{r['loadavg_1min'][0]:4.1f}-{r['loadavg_1min'][1]:<4.1f} {r['compile_s']:6.1f}s")
    print("  (brax's MFLOP column is ours' count at the same sizes; brax does one extra actor "
          "forward for its alpha loss. 'best': the fastest repeat, against the fastest roofline "
          "repeat)")
    if result["train_loop"]:
        print()
        print("train loop on scenario (a), 16 envs, 1 update per iteration (env step + insert + "
              "sample + update)")
        head = (f"{'impl':<5} {'hidden':>7} {'buffer':>16} | {'updates/s':>9} {'env-steps/s':>11} "
                f"{'ours/brax':>9} | note")
        print(head)
        print("-" * len(head))
        for r in result["train_loop"]:
            hid = f"{r['hidden'][0]}x{len(r['hidden'])}"
            buf = f"{r.get('mode', 'filling')} {r.get('buffer_capacity', 100_000) // 1000}k"
            if "error" in r:
                print(f"{r['impl']:<5} {hid:>7} {buf:>16} | error: {r['error']}")
                continue
            cmp = next((c for c in result["comparisons"] if r["impl"] == "ours" and
                        c["what"] == f"train loop, buffer {r['mode']}" and
                        c["hidden"] == r["hidden"]), None)
            ratio = "" if cmp is None else ("refused" if cmp["refused"] else f"{cmp['ratio']:.2f}x")
            print(f"{r['impl']:<5} {hid:>7} {buf:>16} | {r['updates_per_s']:9.1f} "
                  f"{r['env_steps_per_s']:11.0f} {ratio:>9} | {r['note']}")
        for c in result["comparisons"]:
            if c["refused"] and c["what"].startswith("train loop"):
                print(f"  ours / brax, {c['what']}, {c['hidden'][0]}x2 refused: {c['refused']}")
    print()
    print(f"insert of {result['inserts'][0]['batch'] if result['inserts'] else '-'} transitions "
          f"into a FULL buffer (scanned, donated)")
    head = f"{'impl':<5} {'capacity':>10} {'MiB':>6} | {'ms/insert':>10} {'min':>9} {'max':>9}"
    print(head)
    print("-" * len(head))
    for r in result["inserts"]:
        if "error" in r:
            print(f"{r['impl']:<5} {r['capacity']:>10,} | error: {r['error']}")
            continue
        print(f"{r['impl']:<5} {r['capacity']:>10,} {r['buffer_mb']:6.0f} | {r['ms_per_insert']:10.4f} "
              f"{1e3 * r['seconds_per_op_min']:9.4f} {1e3 * r['seconds_per_op_max']:9.4f}")
    print()
    print("targets (reported, not asserted; judged on the medians)")
    for t in result["targets"]:
        d = t.get("direction", ">=")
        got = "-" if t["measured"] is None else f"{t['measured']:.2f}"
        best = "" if t.get("measured_best") is None else f"  (best repeats: {t['measured_best']:.2f})"
        met = "n/a" if t["met"] is None else ("MET" if t["met"] else "NOT MET")
        refused = f"  (ratio refused: {t['refused']})" if t.get("refused") else ""
        print(f"  {t['target']:<52} {d} {t['threshold']:>5}: {got:>7}  {met:<7}{best}{refused}")
    print()
    print(f"load average (1 min) at start {m['loadavg_start'][0]:.1f}, at end {m['loadavg_end'][0]:.1f} "
          f"on {m['cpu_count']} CPUs (cpu = this process's CPU-seconds per wall second while timed)")
    print(f"wall time {m['wall_s']:.0f} s; JSON: {m['out']}")


# ------------------------------------------------------------------------------------ main
def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="smoke run (explicit flags override)")
    p.add_argument("--hidden", type=int_list, help=f"hidden widths (2 layers each), default {FULL['hidden']}")
    p.add_argument("--updates", type=int_list, help=f"updates per scanned call, one per --hidden, "
                                                    f"default {FULL['updates']}")
    p.add_argument("--batch", type=int, help=f"batch size, default {FULL['batch']}")
    p.add_argument("--repeats", type=int, help=f"timed repeats (median), default {FULL['repeats']}")
    p.add_argument("--min-time", type=float, help=f"seconds per repeat at least, default {FULL['min_time']}")
    p.add_argument("--matmul-sizes", type=int_list, help=f"roofline matmul sizes, default {FULL['matmul_sizes']}")
    p.add_argument("--sample-buffer", type=int, help=f"capacity of the sampled buffer, default {FULL['sample_buffer']}")
    p.add_argument("--buffer-sizes", type=int_list, help=f"insert capacities, default {FULL['buffer_sizes']}")
    p.add_argument("--inserts", type=int_list, help=f"inserts per call (ours, brax), default {FULL['inserts']}")
    p.add_argument("--insert-batch", type=int, help=f"transitions per insert, default {FULL['insert_batch']}")
    p.add_argument("--loop-iterations", type=int, help=f"train-loop iterations per call/epoch, "
                                                       f"default {FULL['loop_iterations']}")
    p.add_argument("--loop-full-capacity", type=int, help="buffer capacity (and prefill) of the "
                   f"full-buffer train loops, default {FULL['loop_full_capacity']}")
    p.add_argument("--no-brax", action="store_true", help="skip brax")
    p.add_argument("--no-train-loop", action="store_true", help="skip the train-loop cells")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"JSON path, default {DEFAULT_OUT}")
    p.add_argument("--report", type=Path, metavar="JSON", help="only print the tables of a saved JSON")
    args = p.parse_args(argv)
    if args.report:
        return args
    base = QUICK if args.quick else FULL
    for name, v in base.items():
        if getattr(args, name) is None:
            setattr(args, name, v)
    if len(args.updates) == 1:
        args.updates = args.updates * len(args.hidden)
    if len(args.updates) != len(args.hidden):
        p.error("--updates needs one value, or one per --hidden width")
    if len(args.inserts) == 1:
        args.inserts = args.inserts * 2
    if args.repeats < 1 or args.min_time < 0 or args.batch < 1:
        p.error("--repeats and --batch must be >= 1, --min-time >= 0")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.report:
        result = json.loads(args.report.read_text())
        derive(result["matmul"], result["updates"])
        add_ratios(result)
        print_report(result)
        return 0
    result = build(args)
    result["meta"]["out"] = str(args.out)
    write_json(args.out, result)
    print_report(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
