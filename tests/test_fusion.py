"""Policy transfer (lt_sac.fusion): the FPTM blend, the clamp, frozen pretrained parameters, the
FT-SAC / F-SAC initialisations, compatibility errors, and every transfer algorithm training."""
import dataclasses
import json
import shutil
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import envs
from envs.config import OUTCOMES
from lt_sac.config import make_config
from lt_sac.checkpoint import save_checkpoint
from lt_sac.fusion import check_compatible, fusion_agent, fusion_weights, layer_mask
from lt_sac.nn import mlp_init
from lt_sac.policy import deterministic_action
from lt_sac.runfolder import (CHECKPOINT, CONFIG, SavedConfig, load_pretrained, read_config,
                              with_source, write_config)
from lt_sac.sac import distillation_loss
from lt_sac.trainer import _transition, distill_scenes, make_trainer, teach_rule
from conftest import TINY


def _source(tmp_path_factory, algo):
    """A run folder as ``python -m lt_sac.train`` writes it (one run, its initial carry): the
    tests need the format and the networks, not a trained policy."""
    run_dir = tmp_path_factory.mktemp(f"src-{algo}")
    config = make_config("fast", algo=algo, total_steps=64 + 2 * 80, **TINY)
    trainer = make_trainer(config)
    init = jax.jit(jax.vmap(trainer.init))
    hyper = jax.tree_util.tree_map(lambda x: x[None], config.hyper())
    state = init(jax.random.PRNGKey(0)[None], hyper)
    save_checkpoint(run_dir / CHECKPOINT, jax.device_get(state), {"chunk": 0, "env_steps": 0})
    (run_dir / CONFIG).write_text(json.dumps({"config": config.to_dict(), "sweep": {},
                                              "runs": [{"seed": 0}]}))
    return run_dir


@pytest.fixture(scope="module")
def raw_source(tmp_path_factory):
    return _source(tmp_path_factory, "sac")


@pytest.fixture(scope="module")
def biom_source(tmp_path_factory):
    return _source(tmp_path_factory, "l-sac")


def _target(algo, source, **kw):
    return make_config("fast", algo=algo, pretrained=str(source),
                       total_steps=64 + 2 * 80, **{**TINY, "scenario": "b", **kw})


def _trained(config, chunks=2):
    trainer = make_trainer(config)
    hyper = config.hyper()
    init = jax.jit(trainer.init)
    chunk = jax.jit(trainer.chunk)
    start = init(jax.random.PRNGKey(1), hyper)
    state, metrics = start, None
    for _ in range(chunks):
        state, metrics = chunk(state, hyper)
    return trainer, start, state, metrics


@settings(max_examples=30, deadline=None)
@given(st.floats(-1e3, 1e3), st.floats(0.0, 1.0, width=32, allow_subnormal=False),
       st.floats(0.0, 1.0, width=32, allow_subnormal=False), st.integers(0, 2**16))
def test_fusion_weight_stays_inside_clamp(scale, a, b, seed):
    w_min, w_max = min(a, b), max(a, b)
    params = mlp_init(jax.random.PRNGKey(seed), (5, 8, 8, 2))
    obs = scale * jax.random.normal(jax.random.PRNGKey(seed + 1), (64, 5))
    w = np.asarray(fusion_weights(params, obs, w_min, w_max))
    assert w.shape == (64, 2)
    assert (w >= np.float32(w_min)).all() and (w <= np.float32(w_max)).all()


def test_weight_one_executes_the_pretrained_action():
    pre = mlp_init(jax.random.PRNGKey(0), (6, 8, 4))
    agent = fusion_agent(pre, 6, 2, (8,))
    params = agent.init(jax.random.PRNGKey(1))
    obs = jax.random.normal(jax.random.PRNGKey(2), (32, 6))
    hyper = make_config("fast").hyper()._replace(w_min=jnp.float32(1.0), w_max=jnp.float32(1.0))
    action, logp = agent.sample(params, obs, jax.random.PRNGKey(3), hyper)
    np.testing.assert_array_equal(action, deterministic_action(pre, obs))
    assert np.isfinite(logp).all()
    # with w = 0 the executed action is the new policy's sample
    hyper0 = hyper._replace(w_min=jnp.float32(0.0), w_max=jnp.float32(0.0))
    a0, _ = agent.sample(params, obs, jax.random.PRNGKey(3), hyper0)
    assert not np.allclose(a0, action)


@pytest.mark.slow
def test_t_sac_trains_and_leaves_the_pretrained_actor_untouched(raw_source):
    config = _target("t-sac", raw_source)
    trainer, start, state, metrics = _trained(config)
    pre = load_pretrained(raw_source)
    assert set(state.params.actor) == {"new", "fusion"}  # no pretrained leaf is trained
    changed = jax.tree_util.tree_map(lambda a, b: not np.array_equal(a, b),
                                     start.params.actor, state.params.actor)
    assert all(jax.tree_util.tree_leaves(changed))  # new actor and fusion network both learn
    # the pretrained actor inside the trained agent is bit-identical to the checkpoint's
    obs = state.env_state.obs
    ones = config.hyper()._replace(w_min=jnp.float32(1.0), w_max=jnp.float32(1.0))
    np.testing.assert_array_equal(trainer.agent.act(state.params.actor, obs, ones),
                                  deterministic_action(pre.actor, obs))
    assert 0.0 <= float(metrics["fusion_w_mean"]) <= 1.0
    assert np.isfinite(float(metrics["fusion_w_std"]))


def test_distillation_loss_is_filtered_by_the_critics_and_scaled_by_their_mean_q():
    q = jnp.array([1.0, -2.0, 3.0])
    q_teacher = jnp.array([2.0, -3.0, 3.0])  # better on row 0 only (a tie is not better)
    mode = jnp.array([[0.5, -0.5], [0.1, 0.2], [0.9, 0.9]])
    teacher = jnp.array([[0.0, 0.5], [0.8, -0.8], [-0.9, 0.9]])
    loss, diag = distillation_loss(q, q_teacher, mode, teacher)
    gap0 = 0.5 ** 2 + 1.0 ** 2
    np.testing.assert_allclose(loss, 2.0 * gap0 / 3, rtol=1e-6)  # mean |q| = 2, one row of 3
    np.testing.assert_allclose(diag["distill_share"], 1 / 3, rtol=1e-6)
    gaps = np.sum((np.asarray(mode) - np.asarray(teacher)) ** 2, axis=-1)
    np.testing.assert_allclose(diag["distill_gap"], gaps.mean(), rtol=1e-6)
    grads = jax.grad(lambda q_, m, t: distillation_loss(q_, q_teacher, m, t)[0],
                     argnums=(0, 1, 2))(q, mode, teacher)
    np.testing.assert_array_equal(grads[0], 0.0)  # the filter and the scale are constants
    np.testing.assert_array_equal(grads[2], 0.0)  # the teacher is never trained
    np.testing.assert_allclose(grads[1][0], 2.0 * 2.0 * (mode[0] - teacher[0]) / 3, rtol=1e-6)
    np.testing.assert_array_equal(grads[1][1:], 0.0)
    outside, diag = distillation_loss(q, q_teacher, mode, teacher, jnp.array([0.0, 1.0, 1.0]))
    assert float(outside) == 0.0 and float(diag["distill_share"]) == 0.0  # row 0 is outside
    inside, _ = distillation_loss(q, q_teacher, mode, teacher, jnp.array([1.0, 0.0, 1.0]))
    np.testing.assert_allclose(inside, loss, rtol=1e-6)
    cloned, diag = distillation_loss(q, q_teacher, mode, teacher, jnp.array([1.0, 0.0, 1.0]),
                                     q_filter=False)  # rows 0 and 2, whatever the critics say
    np.testing.assert_allclose(cloned, 2.0 * (gap0 + gaps[2]) / 3, rtol=1e-6)
    np.testing.assert_allclose(diag["distill_share"], 2 / 3, rtol=1e-6)


def test_distill_where_movers_marks_exactly_the_layouts_with_movers(raw_source):
    env_options = (("worlds", "walls,movers"), ("random_layouts", 6), ("episode_pairs", 16))
    config = _target("distill", raw_source, scenario="random", distill_where="movers",
                     env=env_options)
    trainer = make_trainer(config)
    flags = distill_scenes(trainer.env, config)
    np.testing.assert_array_equal(flags, [0, 1, 0, 1, 0, 1])  # layout i is family i % 2
    teach = teach_rule(trainer.env, config)
    near = jax.jit(jax.vmap(teach_rule(trainer.env, dataclasses.replace(config,
                                                                        distill_within=1.0))))
    alone = jax.jit(jax.vmap(teach_rule(trainer.env, dataclasses.replace(
        config, distill_within=1.0, distill_statics_beyond=0.5))))
    clearances = jax.jit(jax.vmap(lambda s: (trainer.env.mover_clearance(s),
                                             trainer.env.static_clearance(s))))
    xy = np.stack(np.meshgrid(*2 * [np.linspace(-2.8, 2.8, 15)]), -1).reshape(-1, 2)
    seen, reset_in = set(), jax.jit(trainer.env.reset_in)
    for scene in range(6):
        state = reset_in(jax.random.PRNGKey(scene), jnp.int32(scene))
        assert float(_transition(state, jnp.zeros(2), state, teach)["teach"]) == scene % 2
        states = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (len(xy),) + x.shape), state)
        states = states.replace(pipeline_state=states.pipeline_state._replace(
            pose=states.pipeline_state.pose.at[:, :2].set(xy)))  # the robot all over the arena
        mover, static = map(np.asarray, clearances(states))
        close, clear = scene % 2 * (mover < 1.0), static >= 0.5
        np.testing.assert_array_equal(near(states), close)
        np.testing.assert_array_equal(alone(states), close & clear)
        seen |= set(zip(close, clear))
    assert seen == {(a, b) for a in (0, 1) for b in (False, True)}  # every case was exercised
    assert teach_rule(trainer.env, dataclasses.replace(config, distill_where="everywhere")) is None


@pytest.mark.parametrize("scenario, forward, clearance_of, outcome_name", [
    ("f", 0.0, "mover_clearance", "collision_moving"),  # standing still: the movers hit it
    ("c", 1.0, "static_clearance", "collision_static")])  # driving straight into its walls
def test_a_clearance_is_negative_exactly_on_a_collision_with_what_it_measures(
        scenario, forward, clearance_of, outcome_name):
    env = envs.make(scenario)
    action = jnp.array([forward, 0.0])
    step = jax.jit(jax.vmap(lambda s: env.step(s, action, auto_reset=False)))
    clearance = jax.jit(jax.vmap(getattr(env, clearance_of)))
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 32))
    assert (np.asarray(clearance(state)) > 0).all()
    live, hits = np.ones(32, bool), 0
    for _ in range(150):
        state = step(state)
        c, outcome = np.asarray(clearance(state)), np.asarray(state.info["outcome"])
        hit = live & (outcome == OUTCOMES.index(outcome_name))
        assert (c[hit] < 0).all() and (c[live & (outcome == 0)] >= 0).all()
        hits, live = hits + hit.sum(), live & (np.asarray(state.done) == 0)
    assert hits >= 4, hits  # the case was exercised


def test_the_mover_clearance_of_an_arena_without_movers_is_inf():
    env = envs.make("a")
    assert np.isinf(float(env.mover_clearance(jax.jit(env.reset)(jax.random.PRNGKey(0)))))


@pytest.mark.slow
def test_distill_pulls_the_new_actor_towards_the_teacher_where_the_critics_prefer_it(raw_source):
    pre = load_pretrained(raw_source)
    gaps, shares = {}, {}
    for weight in (0.0, 50.0):
        config = _target("distill", raw_source, distill=weight)
        trainer, start, state, metrics = _trained(config, chunks=3)
        assert set(start.params.actor[0]) == set(pre.actor[0])  # a plain actor of its own
        obs = state.buffer.data["obs"][:state.buffer.size]
        student = trainer.agent.act(state.params.actor, obs, config.hyper())
        gaps[weight] = float(jnp.mean(jnp.sum((student - deterministic_action(pre.actor, obs)) ** 2,
                                              axis=-1)))
        shares[weight] = float(metrics["distill_share"])
    assert gaps[50.0] < 0.5 * gaps[0.0], gaps
    assert 0.0 < shares[50.0] < 1.0, shares  # the filter passes some of the batch, not all


@pytest.mark.slow
def test_the_teacher_acts_in_the_first_teacher_envs_only(raw_source):
    config = _target("distill", raw_source, teacher_envs=1)
    trainer, _, state, _ = _trained(config, chunks=1)
    pre = load_pretrained(raw_source)
    n, start = config.num_envs, config.prefill_iterations * config.num_envs
    rows = {k: np.asarray(v[start:state.buffer.size]) for k, v in state.buffer.data.items()}
    env_of_row = np.arange(start, state.buffer.size) % n  # each iteration inserts envs 0..n-1
    teacher = np.asarray(deterministic_action(pre.actor, rows["obs"]))
    gap = np.abs(rows["action"] - teacher).max(axis=-1)
    assert gap[env_of_row == 0].max() < 1e-5  # the teacher's deterministic action
    assert gap[env_of_row > 0].min() > 1e-4  # the student's samples


@pytest.mark.slow
@pytest.mark.parametrize("algo, options", [("ft-sac", {}), ("distill", {"distill_init": True})],
                         ids=["ft-sac", "distill-init"])
def test_ft_sac_and_distill_init_start_from_the_pretrained_networks(raw_source, algo, options):
    config = _target(algo, raw_source, **options)
    trainer, start, state, _ = _trained(config, chunks=1)
    pre = load_pretrained(raw_source)
    for got, want in ((start.params.actor, pre.actor), (start.params.critic, pre.critic),
                      (start.params.target_critic, pre.critic)):
        jax.tree_util.tree_map(np.testing.assert_array_equal, got, want)
    moved = jax.tree_util.tree_map(lambda a, b: not np.array_equal(a, b),
                                   start.params.actor, state.params.actor)
    assert all(jax.tree_util.tree_leaves(moved))
    if algo == "distill":  # the student moved away from its start; the teacher is the source
        obs = state.env_state.obs
        np.testing.assert_array_equal(trainer.agent.teacher(obs),
                                      deterministic_action(pre.actor, obs))


@pytest.mark.parametrize("options, message", [
    ({"algo": "ft-sac"}, "distill_init = True applies to algo 'distill', not 'ft-sac'"),
    ({"hidden": (8, 8)}, r"hidden = \(8, 8\) must equal the pretrained run's \(16, 16\)"),
    ({"env": (("episode_pairs", 16), ("privileged", ("movers",)))},
     r"privileged = \['movers'\] must be the pretrained run's \[\]"),
    ({"crossq": True}, "crossq builds its own critics"),
])
def test_distill_init_refuses_what_the_source_networks_cannot_start(raw_source, options, message):
    options = dict(options)  # the parameter itself stays as pytest made it
    with pytest.raises(ValueError, match=message):
        make_trainer(_target(options.pop("algo", "distill"), raw_source, distill_init=True,
                             **options))


@pytest.mark.slow
def test_f_sac_freezes_exactly_the_first_layers(raw_source):
    config = _target("f-sac", raw_source, frozen_layers=1)
    _, start, state, _ = _trained(config)
    for net in ("actor", "critic"):
        before, after = getattr(start.params, net), getattr(state.params, net)
        for k in ("w", "b"):
            np.testing.assert_array_equal(before[0][k], after[0][k])
            for i in range(1, len(before)):
                assert not np.array_equal(before[i][k], after[i][k]), (net, i, k)


def test_layer_mask_marks_leading_layers():
    params = mlp_init(jax.random.PRNGKey(0), (3, 4, 4, 2))
    mask = layer_mask(params, 2)
    assert [float(m["w"].max()) for m in mask] == [0.0, 0.0, 1.0]


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["lt-sac", "residual"])
def test_other_transfer_algorithms_train(algo, raw_source, biom_source):
    source = biom_source if algo == "lt-sac" else raw_source
    _, _, state, metrics = _trained(_target(algo, source))
    assert np.isfinite(float(metrics["critic_loss"]))
    assert float(metrics["episodes"]) >= 0


@pytest.mark.slow
def test_zero_shot_acts_as_the_pretrained_policy(raw_source):
    config = _target("zero-shot", raw_source)
    trainer = make_trainer(config)
    pre = load_pretrained(raw_source)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0), config.hyper())
    obs = state.env_state.obs
    np.testing.assert_array_equal(trainer.agent.act(state.params.actor, obs, config.hyper()),
                                  deterministic_action(pre.actor, obs))


def test_incompatible_pretrained_run_names_both_sides(biom_source):
    pre = load_pretrained(biom_source)
    with pytest.raises(ValueError, match=r"observation size 36 vs 45.*'biom', 'raw'"):
        check_compatible(pre, 45, 2, {"observation": "raw"})
    out = subprocess.run([sys.executable, "-m", "lt_sac.train", "--algo", "t-sac", "--scenario", "b",
                          "--pretrained", str(biom_source), "--quiet"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert "biom" in out.stderr and "raw" in out.stderr and "Traceback" not in out.stderr


@pytest.mark.slow
@pytest.mark.parametrize("memory", [(), (("progress_memory", 10),),
                                    (("progress_memory", 10), ("trail_memory", 5))])
def test_a_single_scan_source_acts_on_the_newest_scan_of_a_stacked_target(biom_source, memory):
    env = (("history", 3),) + memory
    config = _target("residual", biom_source, env=env)
    trainer = make_trainer(config)
    pre = load_pretrained(biom_source)
    obs = jax.jit(jax.vmap(trainer.env.reset))(jax.random.split(jax.random.PRNGKey(0), 8)).obs
    assert obs.shape == (8, 3 * 32 + 4 + 2 * len(memory))
    params = trainer.agent.init(jax.random.PRNGKey(1))
    newest = jnp.concatenate([obs[:, :32], obs[:, 96:100]], axis=1)  # the source's 36-d view
    expected = jnp.clip(deterministic_action(pre.actor, newest) + deterministic_action(params, obs),
                        -1.0, 1.0)
    np.testing.assert_allclose(trainer.agent.act(params, obs, config.hyper()), expected, atol=1e-6)
    # Fine-tuning starts from the source's networks, so their input must match exactly.
    with pytest.raises(ValueError, match=r"'history': \(None, 3\)|'history': \(1, 3\)"):
        make_trainer(_target("ft-sac", biom_source, env=env))
    if memory:  # a memory only the source has: the target cannot rebuild it for the source
        with pytest.raises(ValueError, match=r"'progress_memory': \(10, None\)"):
            check_compatible(pre._replace(env_options={**pre.env_options, **dict(memory)}),
                             3 * 32 + 4, 2, {"history": 3}, "residual")


def test_transfer_without_pretrained_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="pretrained"):
        make_config("fast", algo="t-sac")
    (tmp_path / "config.json").write_text("{}")
    config = make_config("fast", algo="t-sac", pretrained=str(tmp_path))  # pure data: no disk read
    with pytest.raises(ValueError, match="no checkpoint.npz"):
        with_source(config)


def test_a_transfer_config_loads_after_its_source_folder_moved(biom_source, tmp_path):
    """The source's observation options travel in the transfer run's config.json (source_env)."""
    config = with_source(_target("ft-sac", biom_source))
    assert dict(config.source_env)["observation"] == "biom"
    run = tmp_path / "target"
    run.mkdir()
    write_config(run, SavedConfig(config, {}, [{"seed": 0}]))
    moved = tmp_path / "moved"
    shutil.move(str(biom_source), str(moved))
    try:
        loaded = read_config(run).config
        assert loaded == config and loaded.env_options()["observation"] == "biom"
    finally:
        shutil.move(str(moved), str(biom_source))
