"""What prioritised replay costs per training iteration: the training chunk (``Trainer.chunk``:
env steps, inserts, draws, updates) of one arena and preset with uniform replay and with
``priority_alpha`` > 0 (``lt_sac.priority``), both compiled in one process and timed in turns
(``harness.run_interleaved``), so that a change of load hits them alike. Ratios against uniform
replay, under the same load only (``harness.comparisons``).

    python benchmarks/replay_cost.py [--scenario f] [--preset cautious] [--alphas 0,0.6]
        [--repeats 5] [--min-time 5] [--out benchmarks/results/replay_cost.json]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import jax

import harness
from lt_sac.config import PRESETS, make_config
from lt_sac.trainer import make_trainer

DEFAULT_OUT = harness.ROOT / "benchmarks" / "results" / "replay_cost.json"


def chunk_cell(scenario: str, preset: str, alpha: float) -> harness.Cell:
    """The compiled chunk of ``preset`` on ``scenario`` with ``priority_alpha = alpha``, from the
    state after its prefill (one op: one iteration)."""
    config = make_config(preset, scenario=scenario, priority_alpha=alpha)
    trainer = make_trainer(config)
    hyper = config.hyper()
    state = harness.fresh(jax.jit(trainer.init)(jax.random.PRNGKey(0), hyper))
    compiled, compile_s = harness.compile_ahead(lambda s, h: trainer.chunk(s, h)[0], state, hyper)
    return harness.Cell(f"priority_alpha={alpha:g}", lambda s: compiled(s, hyper), state,
                        config.chunk_iterations, compile_s, priority_alpha=alpha,
                        buffer_size=config.buffer_size, batch_size=config.batch_size)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="f")
    p.add_argument("--preset", default="cautious", choices=sorted(PRESETS))
    p.add_argument("--alphas", default="0,0.6", help="priority_alpha values, the first the base")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--min-time", type=float, default=5.0, help="seconds per repeat at least")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = p.parse_args(argv)
    try:  # every value checked before anything compiles
        alphas = [float(a) for a in args.alphas.split(",")]
        for a in alphas:
            make_config(args.preset, scenario=args.scenario, priority_alpha=a)
    except ValueError as exc:
        p.error(f"--alphas {args.alphas!r}: {exc}")
    cells = [chunk_cell(args.scenario, args.preset, a) for a in alphas]
    harness.run_interleaved(cells, args.repeats, args.min_time, "chunks")
    results = [c.result() for c in cells]
    ratios = harness.comparisons(
        [({"cell": r["name"], "base": results[0]["name"]}, r, results[0]) for r in results[1:]],
        "seconds_per_op")
    for r in results:
        print(f"{r['name']}: {r['seconds_per_op'] * 1e3:.3f} ms per iteration "
              f"(min {r['seconds_per_op_min'] * 1e3:.3f})")
    for row in ratios:
        print(f"{row['cell']} / {row['base']}: " + (f"{row['ratio']:.2f}x" if row["ratio"] is not None
                                              else f"refused: {row['refused']}"))
    harness.write_json(args.out, dict(meta=harness.run_meta(scenario=args.scenario,
                                                             preset=args.preset),
                                      cells=results, ratios=ratios))
    print(f"JSON: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
