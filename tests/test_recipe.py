"""The learner options of the recipe (README, "Recipe"): layer normalisation carried by the
networks' parameters, the delayed actor step under vmap, CrossQ, their validation, the presets,
the running average of the policy, and the recipe table's readings and ``--only`` (how a
transfer run treats a source trained with observation statistics is in test_normalize.py, beside
the run it uses)."""
import dataclasses
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from experiments import recipe
from experiments.common import FULL, read_table, write_table
from experiments.recipe import annotate
from lt_sac.config import PRESET_ENV, PRESETS, TrainConfig, make_config
from lt_sac.nn import (BRN_EPS, BRN_MOMENTUM, BatchRenorm, LayerNorm, batch_renorm, mlp_apply,
                       mlp_init)
from lt_sac.runfolder import write_json, write_metrics
from lt_sac.sac import critic_apply_train, gaussian_agent, sac_init, sac_update
from lt_sac.trainer import make_trainer, moving_average, policy_params
from conftest import Bandit, numpy_mlp

SIZES = (5, 16, 16, 3)


def test_layer_norm_marks_the_hidden_layers_and_keeps_the_leaves():
    key = jax.random.PRNGKey(0)
    plain, normed = mlp_init(key, SIZES), mlp_init(key, SIZES, layer_norm=True)
    assert [("norm" in layer) for layer in normed] == [True, True, False]
    assert isinstance(normed[0]["norm"], LayerNorm)
    flat = lambda p: jax.tree_util.tree_flatten_with_path(p)[0]
    assert [jax.tree_util.keystr(k) for k, _ in flat(plain)] == \
        [jax.tree_util.keystr(k) for k, _ in flat(normed)]  # the same checkpoint key paths
    for (_, a), (_, b) in zip(flat(plain), flat(normed)):
        np.testing.assert_array_equal(a, b)


def test_layer_norm_forward_matches_the_float64_reference():
    params = mlp_init(jax.random.PRNGKey(1), SIZES, layer_norm=True)
    x = jax.random.normal(jax.random.PRNGKey(2), (32, 5)) * 3.0
    np.testing.assert_allclose(mlp_apply(params, x), numpy_mlp(params, x, True), rtol=1e-4, atol=1e-5)
    plain = [{k: v for k, v in layer.items() if k != "norm"} for layer in params]
    np.testing.assert_allclose(mlp_apply(plain, x), numpy_mlp(plain, x, False), rtol=1e-4, atol=1e-5)
    assert not np.allclose(mlp_apply(params, x), mlp_apply(plain, x), atol=1e-2)


def test_layer_norm_makes_the_scale_of_a_hidden_layer_irrelevant():
    """Scaling a normalised layer's weights and bias by c > 0 leaves the output unchanged; without
    the normalisation it scales what follows."""
    params = mlp_init(jax.random.PRNGKey(3), SIZES, layer_norm=True)
    x = jax.random.normal(jax.random.PRNGKey(4), (32, 5))
    scaled = [dict(layer) for layer in params]
    scaled[0] = {**params[0], "w": 7.0 * params[0]["w"], "b": 7.0 * params[0]["b"]}
    np.testing.assert_allclose(mlp_apply(scaled, x), mlp_apply(params, x), rtol=1e-4, atol=1e-5)
    strip = lambda p: [{k: v for k, v in layer.items() if k != "norm"} for layer in p]
    assert not np.allclose(mlp_apply(strip(scaled), x), mlp_apply(strip(params), x), atol=1e-2)


@pytest.mark.parametrize("layer_norm, actor, critic", [("none", False, False),
                                                       ("critic", False, True),
                                                       ("actor", True, False),
                                                       ("both", True, True)])
def test_the_config_picks_which_networks_are_normalised(layer_norm, actor, critic):
    config = make_config(hidden=(8, 8), layer_norm=layer_norm)
    trainer = make_trainer(config)
    params = jax.eval_shape(trainer.init, jax.random.PRNGKey(0), config.hyper()).params
    has = lambda net: ["norm" in layer for layer in net]
    assert has(params.actor) == [actor, actor, False]
    assert has(params.critic) == has(params.target_critic) == [critic, critic, False]


# -------------------------------------------------------------------------------- validation
@pytest.mark.parametrize("fields, message", [
    (dict(layer_norm="all"), "layer_norm = 'all' is unknown"),
    (dict(n_step=0), "n_step = 0 must be an integer >= 1"),
    (dict(n_step=3, num_envs=16, buffer_size=1000), "must be a multiple of num_envs"),
    (dict(n_step=3, num_envs=16, learning_starts=32), "learning_starts >= n_step * num_envs = 48"),
    (dict(actor_every=0), "actor_every = 0 must be an integer >= 1"),
    (dict(actor_every=3, chunk_iterations=500), "actor_every = 3 must divide"),
    (dict(policy_average=1.0), "policy_average = 1.0 must be in [0, 1)"),
    (dict(policy_average=-0.5), "policy_average = -0.5 must be in [0, 1)"),
    (dict(algo="residual", pretrained="src", obs_norm=True), "obs_norm applies to sac and l-sac"),
    (dict(algo="residual", pretrained="src", layer_norm="both"), "allowed: none, critic"),
    (dict(algo="ft-sac", pretrained="src", layer_norm="critic"), "allowed: none)"),
])
def test_bad_recipe_options_name_the_value_and_what_is_allowed(fields, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        TrainConfig(**fields)


def test_good_recipe_options_pass():
    TrainConfig(n_step=3, num_envs=16, buffer_size=1600, learning_starts=48, actor_every=4,
                chunk_iterations=2, updates_per_iteration=2, layer_norm="both", obs_norm=True)
    TrainConfig(algo="t-sac", pretrained="src", layer_norm="critic")


# ------------------------------------------------------------------------- the delayed actor
@pytest.mark.parametrize("per_iteration, every, iterations", [
    (1, 2, 10), pytest.param(2, 4, 6, marks=pytest.mark.slow), pytest.param(3, 1, 4, marks=pytest.mark.slow)])
def test_the_actor_steps_on_every_kth_update_under_vmap(per_iteration, every, iterations):
    config = make_config(hidden=(8,), num_envs=4, batch_size=16, buffer_size=512,
                         learning_starts=16, chunk_iterations=iterations,
                         updates_per_iteration=per_iteration, actor_every=every,
                         total_steps=16 + 4 * iterations)
    trainer = make_trainer(config, Bandit())
    hyper = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), config.hyper())
    keys = jnp.stack([jax.random.PRNGKey(0), jax.random.PRNGKey(1)])
    run = jax.vmap(lambda k, h: trainer.chunk(trainer.init(k, h), h))
    state, metrics = jax.jit(run)(keys, hyper)
    updates = iterations * per_iteration
    np.testing.assert_array_equal(state.opt.critic.step, [updates, updates])
    np.testing.assert_array_equal(state.opt.actor.step, [updates // every] * 2)
    np.testing.assert_array_equal(state.opt.alpha.step, [updates // every] * 2)
    assert np.isfinite(np.asarray(metrics["actor_loss"])).all()
    # The gate's predicate is the update's place in the chunk, not batched over the seeds: under
    # vmap it stays a branch (a batched predicate would become a select running both).
    assert ("cond" in str(jax.make_jaxpr(run)(keys, hyper))) == (every > 1)


# ------------------------------------------------------------------- the policy's average
def test_the_policy_average_follows_the_actor_and_leaves_training_unchanged():
    """The average after two chunks of three iterations is ``m <- m + (1 - w) (actor - m)`` over
    the six actors, iteration by iteration, of a run without it (chunks of one; a float64
    recurrence on the host) from the actor after the prefill; the policy acts with it, and every
    other leaf of the state is what that run reaches."""
    weight = 0.75
    fields = dict(hidden=(8,), num_envs=4, batch_size=16, buffer_size=256, learning_starts=16,
                  total_steps=16 + 4 * 6)
    averaged = make_trainer(make_config(policy_average=weight, chunk_iterations=3, **fields), Bandit())
    plain = make_trainer(make_config(chunk_iterations=1, **fields), Bandit())
    key, hyper = jax.random.PRNGKey(0), averaged.config.hyper()
    a, b = (jax.jit(t.init)(key, hyper) for t in (averaged, plain))
    for x, y in zip(jax.tree_util.tree_leaves(a.actor_average), jax.tree_util.tree_leaves(b.params.actor)):
        np.testing.assert_array_equal(x, y)  # starts as the actor after the prefill
    assert b.actor_average is None
    expected = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), b.params.actor)
    chunk = jax.jit(plain.chunk)
    for _ in range(6):
        b, _ = chunk(b, hyper)
        expected = jax.tree_util.tree_map(lambda m, x: m + (1 - weight) * (np.asarray(x) - m),
                                          expected, b.params.actor)
    chunk_averaged = jax.jit(averaged.chunk)
    for _ in range(2):
        a, _ = chunk_averaged(a, hyper)
    for got, want in zip(jax.tree_util.tree_leaves(a.actor_average), jax.tree_util.tree_leaves(expected)):
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    rest = jax.tree_util.tree_flatten_with_path(a._replace(actor_average=None))[0]
    assert len(rest) == len(jax.tree_util.tree_leaves(b))
    for (path, x), y in zip(rest, jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(x, y, err_msg=jax.tree_util.keystr(path))
    assert policy_params(a) is a.actor_average and policy_params(b) is b.params.actor
    gap = jax.tree_util.tree_map(lambda m, x: float(jnp.max(jnp.abs(m - x))), a.actor_average,
                                 a.params.actor)
    assert max(jax.tree_util.tree_leaves(gap)) > 1e-4  # the average lags the trained actor


def test_a_frozen_leaf_stays_bit_for_bit_in_the_average():
    """A frozen leaf (f-sac's first layers) equals its average; ``w m + (1 - w) x`` would move 8
    of these 64 values by rounding, the difference form none."""
    x = jax.random.normal(jax.random.PRNGKey(5), (64,)) * 1e3
    np.testing.assert_array_equal(moving_average({"frozen": x}, {"frozen": x}, 0.999)["frozen"], x)


# ------------------------------------------------------------------- the table's readings
def test_the_recipe_table_reads_the_last_minute_and_the_first_times(tmp_path):
    """Hand-made metrics of a 2-seed cell: evaluations every 20 s of training to 100 s, then the
    final one; the last minute is 40-100 s."""
    evals = [[0.5, 0.1], [0.92, 0.3], [0.88, 0.96], [0.97, 0.91], [0.95, 0.99]]  # 20 .. 100 s
    lines = [{"chunk": i, "env_steps": 1000 * (i + 1), "updates": 100 * (i + 1),
              "wall_time": 20.0 * (i + 1), "eval_success": e} for i, e in enumerate(evals)]
    lines.append({"chunk": 5, "env_steps": 6000, "updates": 600, "wall_time": 120.0})
    run_dir = tmp_path / "cell"
    run_dir.mkdir()
    write_metrics(run_dir, lines)
    write_json(run_dir / "summary.json", {"status": "finished", "eval_success": [0.9, 1.0],
                                          "compile_s": {"chunk": 30.0, "alongside": 25.0}})
    row = {"cell": "cell"}
    annotate([row], tmp_path, {"cell": [1.5, 2.5]})
    # last minute of 120 s: the evaluations at 60, 80, 100 s and the final one at 120 s
    last = np.array([[0.88, 0.96], [0.97, 0.91], [0.95, 0.99], [0.9, 1.0]])
    assert row["hold_evaluations"] == 4
    assert row["pooled"] == pytest.approx(last.mean())
    assert row["pooled_min"] == pytest.approx(last.mean(axis=0).min())
    assert row["strict_min"] == 0.88 and row["held"] == 1
    assert row["reached90"] == 2 and row["t90"] == pytest.approx((40.0 + 60.0) / 2)
    assert row["steps90"] == pytest.approx((2000 + 3000) / 2)
    assert row["reached95"] == 2 and row["t95"] == pytest.approx((80.0 + 60.0) / 2)
    assert row["updates95"] == pytest.approx((400 + 300) / 2)
    assert (row["wall_s"], row["env_steps"], row["updates"]) == (120.0, 6000, 600)
    assert row["start_s"] == 30.0 and row["load"] == "1.5-2.5"


def test_a_table_reads_back_as_it_was_written(tmp_path):
    rows = [{"cell": "x", "seeds": 5, "S": 0.25, "S_ci95": 0.125, "label": "a, b", "t90": None},
            {"cell": "y", "seeds": 3, "S": 1.0, "S_ci95": None, "label": "c", "t90": 12.5}]
    write_table(rows, recipe.COLUMNS, tmp_path / "t")
    assert read_table(tmp_path / "t") == rows


def test_only_retrains_the_named_variants_and_keeps_the_other_rows(tmp_path, monkeypatch):
    """``--only``: the named variant's rows are evaluated anew, every other row is the table's,
    in the grid's order."""
    grid = recipe.cells(FULL)
    for c in grid:  # every cell finished: nothing to train
        (tmp_path / "runs" / c.name).mkdir(parents=True)
        write_json(tmp_path / "runs" / c.name / "summary.json", {"status": "finished"})
    old = [{"cell": c.name, "scenario": c.scenario, "label": "old", "pooled": 0.5} for c in grid]
    write_table(old[::-1], recipe.COLUMNS, tmp_path / "out" / recipe.NAME)
    evaluated = []

    def evaluate(cells, *args):
        evaluated.extend(c.name for c in cells)
        return [{"cell": c.name, "scenario": c.scenario, "label": "new", "pooled": 0.75}
                for c in cells]

    monkeypatch.setattr(recipe, "evaluate_rows", evaluate)
    monkeypatch.setattr(recipe, "annotate", lambda rows, runs, loads: None)
    where = ["--out", str(tmp_path / "out"), "--runs", str(tmp_path / "runs")]
    assert recipe.main(["--only", "fast,proximity-400k"] + where) == 0
    assert evaluated == ["sac-c-fast", "sac-f-fast", "sac-f-proximity-400k", "sac-a-fast"]
    table = read_table(tmp_path / "out" / recipe.NAME)
    assert [r["cell"] for r in table] == [c.name for c in grid]
    assert {r["cell"] for r in table if r["label"] == "new"} == set(evaluated)
    assert all(r["pooled"] == (0.75 if r["label"] == "new" else 0.5) for r in table)


@pytest.mark.parametrize("only, needle", [("fast,nonsense", "unknown name(s) ['nonsense']"),
                                          ("fast", "no table")])
def test_only_refuses_an_unknown_variant_or_a_missing_table(only, needle, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        recipe.main(["--only", only, "--out", str(tmp_path), "--runs", str(tmp_path)])
    assert exit_.value.code == 2 and needle in capsys.readouterr().err


@pytest.mark.parametrize("algo", ["sac", "l-sac"])
def test_every_preset_makes_a_valid_config_with_its_env(algo):
    """Each preset's fields pass validation together (e.g. the recipe's n_step with its buffer and
    prefill) and its env options are ones ``envs.EnvConfig`` accepts."""


    fields = {f.name for f in dataclasses.fields(envs.EnvConfig)}
    for preset in PRESETS:
        config = make_config(preset, algo=algo)
        options = config.env_options()
        assert set(PRESET_ENV[preset]) <= set(options) <= fields
        envs.EnvConfig(scenario=config.scenario, **options)
        assert all(getattr(config, k) == v for k, v in PRESETS[preset].items())


def test_a_preset_reward_never_silently_replaces_ibrm():
    with pytest.raises(ValueError, match="would replace lt-sac's IBRM"):
        make_config("recipe", algo="lt-sac", pretrained="src")
    chosen = make_config("recipe", algo="lt-sac", pretrained="src", env=(("reward", "ibrm"),))
    assert chosen.env_options()["reward"] == "ibrm"
    assert make_config("fast", algo="lt-sac", pretrained="src").env_options()["reward"] == "ibrm"


# ------------------------------------------------------------------------------------ CrossQ
def test_batch_renorm_against_numpy_and_its_fixed_point():
    h = np.random.default_rng(0).normal(2.0, 3.0, size=(64, 5)).astype(np.float32)
    stats = BatchRenorm(jnp.asarray([0.0, 1.0, 2.0, 3.0, 4.0]), jnp.asarray([1.0, 4.0, 9.0, 0.5, 100.0]))
    out, moved = batch_renorm(jnp.asarray(h), stats, train=True)
    mu, var = h.mean(0), h.var(0)
    sigma, sigma_b = np.sqrt(np.asarray(stats.var) + BRN_EPS), np.sqrt(var + BRN_EPS)
    r = np.clip(sigma_b / sigma, 1 / 3, 3)
    d = np.clip((mu - np.asarray(stats.mean)) / sigma, -5, 5)
    np.testing.assert_allclose(out, (h - mu) / sigma_b * r + d, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(moved.mean, np.asarray(stats.mean) + BRN_MOMENTUM * (mu - stats.mean), rtol=1e-5)
    np.testing.assert_allclose(moved.var, np.asarray(stats.var) + BRN_MOMENTUM * (var - stats.var), rtol=1e-5)
    # evaluation: the running statistics, unmoved
    out, same = batch_renorm(jnp.asarray(h), stats, train=False)
    np.testing.assert_allclose(out, (h - np.asarray(stats.mean)) / sigma, rtol=1e-5)
    assert same is stats
    # running statistics equal to the batch's: r = 1, d = 0, training and evaluation agree
    at_batch = BatchRenorm(jnp.asarray(mu), jnp.asarray(var))
    np.testing.assert_allclose(batch_renorm(jnp.asarray(h), at_batch, True)[0],
                               batch_renorm(jnp.asarray(h), at_batch, False)[0], rtol=1e-4, atol=1e-5)


def test_crossq_update_targets_the_joint_batch_and_keeps_no_target_critics():
    obs_size, act_size = 3, 2
    config = make_config(hidden=(16, 16), gamma=0.9, crossq=True)
    agent = gaussian_agent(obs_size, act_size, config.hidden)
    hyper = config.hyper()
    params, opt = sac_init(jax.random.PRNGKey(0), agent, obs_size, act_size, config.hidden, hyper,
                           critic_batch_renorm=True)
    assert all(isinstance(layer["norm"], type(params.critic[0]["norm"])) for layer in params.critic[:-1])
    k = jax.random.split(jax.random.PRNGKey(1), 4)
    n = 32
    batch = {"obs": jax.random.normal(k[0], (n, obs_size)),
             "action": jax.random.uniform(k[1], (n, act_size), minval=-1, maxval=1),
             "reward": jax.random.normal(k[2], (n,)), "next_obs": jax.random.normal(k[3], (n, obs_size)),
             "terminated": jnp.asarray(np.tile([0.0, 1.0], n // 2)), "truncated": jnp.zeros(n)}
    key = jax.random.PRNGKey(2)
    update = jax.jit(lambda p, o, b, k: sac_update(p, o, b, k, hyper, agent, crossq=True))
    new, _, diag = update(params, opt, batch, key)
    # the loss of the joint forward, its second half the (stopped) bootstrap
    k_next, _ = jax.random.split(key)
    a_next, logp = agent.sample(params.actor, batch["next_obs"], k_next, hyper)
    both, _ = critic_apply_train(params.critic, jnp.concatenate([batch["obs"], batch["next_obs"]]),
                                 jnp.concatenate([batch["action"], a_next]))
    both = np.asarray(both, np.float64)
    alpha = float(np.exp(params.log_alpha))
    y = np.asarray(batch["reward"]) + 0.9 * (1 - np.asarray(batch["terminated"])) * \
        (both[:, n:].min(axis=0) - alpha * np.asarray(logp))
    assert float(diag["critic_loss"]) == pytest.approx(np.mean(np.sum((both[:, :n] - y) ** 2, axis=0)),
                                                       rel=1e-4)
    # no target critics: they are the critics; the first layer's running mean moved by the batch
    for a, b in zip(jax.tree_util.tree_leaves(new.target_critic), jax.tree_util.tree_leaves(new.critic)):
        np.testing.assert_array_equal(a, b)
    x = np.concatenate([np.concatenate([batch["obs"], batch["next_obs"]]),
                        np.concatenate([batch["action"], a_next])], axis=1)
    h = np.einsum("bi,tio->tbo", x, np.asarray(params.critic[0]["w"])) + \
        np.asarray(params.critic[0]["b"])[:, None]
    np.testing.assert_allclose(new.critic[0]["norm"].mean, BRN_MOMENTUM * h.mean(axis=1), rtol=1e-4,
                               atol=1e-6)
    assert not np.array_equal(new.critic[0]["w"], params.critic[0]["w"])


def test_crossq_trains_in_the_trainer():
    config = make_config(hidden=(16, 16), num_envs=4, batch_size=32, buffer_size=512,
                         learning_starts=64, chunk_iterations=20, total_steps=144, crossq=True)
    trainer = make_trainer(config, Bandit())
    hyper = config.hyper()
    run = jax.jit(lambda k: trainer.chunk(trainer.init(k, hyper), hyper))
    state, metrics = run(jax.random.PRNGKey(0))
    assert all(np.isfinite(float(metrics[k])) for k in ("critic_loss", "actor_loss", "q"))
    assert float(jnp.max(jnp.abs(state.params.critic[0]["norm"].mean))) > 0  # the statistics moved
    with pytest.raises(ValueError, match="crossq renormalises the critics' batches"):
        make_config(crossq=True, layer_norm="both")
