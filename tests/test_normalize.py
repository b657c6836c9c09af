"""Running observation statistics: Chan's parallel update against float64 NumPy over all the data,
the normalisation against the NumPy formula a robot-side controller uses, and in the trainer: the
statistics fold in exactly the observations acted on, every network carries them (so the actor
acts on raw observations wherever it is applied, the statistics as they are), training with them
is invariant to shifted observations, and checkpoints hold them; in transfer, a pretrained
source keeps its own statistics and layer norms (loaded, acting frozen, fine-tuned)."""
import json
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State

from lt_sac.checkpoint import load_checkpoint, save_checkpoint
from lt_sac.config import make_config
from lt_sac.normalize import CLIP, VAR_EPS, RunningStats, init_stats, normalize, update_stats
from lt_sac.policy import deterministic_action
from lt_sac.runfolder import CHECKPOINT, CONFIG, load_pretrained
from lt_sac.trainer import make_trainer, policy_params
from conftest import TINY, ProbeEnv, numpy_mlp


@pytest.fixture(scope="module")
def normed_run():
    """A sac run on (a) with layer norm in actor and critics and observation statistics
    (``TINY``, one chunk): (config, trainer, hyper, state after init, state after the chunk),
    shared by the statistics and the transfer tests below (one compile of init and chunk)."""
    config = make_config("fast", total_steps=64 + 80, layer_norm="both", obs_norm=True, **TINY)
    trainer = make_trainer(config)
    hyper = config.hyper()
    start = jax.jit(trainer.init)(jax.random.PRNGKey(0), hyper)
    end, _ = jax.jit(trainer.chunk)(start, hyper)
    return SimpleNamespace(config=config, trainer=trainer, hyper=hyper,
                           start=jax.device_get(start), end=jax.device_get(end))


def numpy_normalize(mean, var, obs):
    """The formula a NumPy-only controller reproduces (float32 throughout)."""
    mean, var, obs = (np.asarray(x, np.float32) for x in (mean, var, obs))
    return np.clip((obs - mean) / np.sqrt(var + np.float32(VAR_EPS)), -CLIP, CLIP)


@pytest.mark.parametrize("splits", [(1,), (7, 1, 30), (64, 64, 3, 1, 100)])
def test_batched_updates_give_the_statistics_of_all_the_data(splits):
    rng = np.random.default_rng(0)
    data = rng.normal([0.5, -3.0, 10.0], [0.1, 2.0, 0.01], size=(sum(splits), 3))
    stats, start = init_stats(3), 0
    for n in splits:
        stats = update_stats(stats, jnp.asarray(data[start:start + n], jnp.float32))
        start += n
    assert float(stats.count) == sum(splits)
    np.testing.assert_allclose(stats.mean, data.mean(axis=0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(stats.var, data.var(axis=0), rtol=2e-4, atol=1e-7)


def test_the_first_batch_replaces_the_empty_statistics():
    x = jnp.asarray([[1.0, 2.0], [3.0, 6.0]])
    stats = update_stats(init_stats(2), x)
    np.testing.assert_allclose(stats.mean, [2.0, 4.0])
    np.testing.assert_allclose(stats.var, [1.0, 4.0])
    # Empty statistics normalise as the identity (up to VAR_EPS).
    np.testing.assert_allclose(normalize(init_stats(2), x), x / np.sqrt(1 + VAR_EPS), rtol=1e-7)


def test_normalize_matches_the_numpy_formula_and_clips():
    rng = np.random.default_rng(1)
    mean = rng.normal(size=45).astype(np.float32)
    var = np.abs(rng.normal(size=45)).astype(np.float32) ** 3  # some far below VAR_EPS
    obs = rng.normal(scale=3.0, size=(256, 45)).astype(np.float32)
    stats = RunningStats(jnp.asarray(mean), jnp.asarray(var), jnp.float32(1000))
    got = np.asarray(jax.jit(normalize)(stats, jnp.asarray(obs)))
    np.testing.assert_allclose(got, numpy_normalize(mean, var, obs), rtol=2e-6, atol=2e-6)
    assert got.max() == CLIP and got.min() == -CLIP  # the near-constant entries saturate


# ------------------------------------------------------------------------------------- trainer
def test_statistics_are_those_of_every_observation_acted_on(normed_run):
    """The buffer holds, raw, the observation of every transition: the statistics after the
    prefill and after a chunk are those of the buffer's observations (not yet wrapped)."""
    config, state0, state1 = normed_run.config, normed_run.start, normed_run.end
    for state, n in ((state0, config.prefill_iterations * 4),
                     (state1, (config.prefill_iterations + config.chunk_iterations) * 4)):
        obs = np.asarray(state.buffer.data["obs"][:n], np.float64)
        assert int(state.buffer.size) == n and float(state.obs_stats.count) == n
        np.testing.assert_allclose(state.obs_stats.mean, obs.mean(axis=0), rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(state.obs_stats.var, obs.var(axis=0), rtol=1e-3, atol=1e-6)
    assert not np.allclose(state0.obs_stats.mean, state1.obs_stats.mean)


def test_every_network_carries_the_current_statistics(normed_run):
    state0, state1 = normed_run.start, normed_run.end
    for state in (state0, state1):
        twins = jax.tree_util.tree_map(lambda x: np.stack([x, x]), state.obs_stats)
        for net, want in ((state.params.actor, state.obs_stats), (state.params.critic, twins)):
            for a, b in zip(net[0]["input_norm"], want):
                np.testing.assert_array_equal(a, b)
        # The target critics' copy is written with the others, then Polyak-averaged with them by
        # the iteration's updates: equal up to float32 rounding.
        for a, b in zip(state.params.target_critic[0]["input_norm"], twins):
            np.testing.assert_allclose(a, b, rtol=1e-6)


def test_the_evaluation_policy_acts_on_raw_observations_with_the_statistics_as_they_are(normed_run):
    """``Trainer.act`` on ``policy_params(state)``, as evaluation and recording apply it, is the
    network on ``normalize(stats, obs)``; acting reads the statistics, never moves them."""
    trainer, hyper, state = normed_run.trainer, normed_run.hyper, normed_run.end
    obs = jax.random.uniform(jax.random.PRNGKey(3), (64, state.obs_stats.mean.shape[0]),
                             minval=-1.0, maxval=1.0)
    act = jax.jit(trainer.act)
    got = np.asarray(act(policy_params(state), obs, hyper))
    bare = [{k: v for k, v in layer.items() if k != "input_norm"} for layer in state.params.actor]
    want = deterministic_action(bare, normalize(state.obs_stats, obs))
    np.testing.assert_allclose(got, want, atol=1e-6)  # jitted against eager: rounding only
    assert not np.allclose(got, deterministic_action(bare, obs), atol=1e-3)
    np.testing.assert_array_equal(act(policy_params(state), obs, hyper), got)


class Point(ProbeEnv):
    """A point pushed by the action in the plane, rewarded for staying near the origin; the
    observation is its position plus ``shift`` (smooth dynamics, no episode end)."""
    OBS_SIZE = 2
    ACT_SIZE = 2

    def __init__(self, shift: float):
        self.shift = shift

    def reset(self, rng):
        x = jax.random.uniform(rng, (2,), minval=-1.0, maxval=1.0)
        z = jnp.zeros(())
        return State(pipeline_state=x, obs=x + self.shift, reward=z, done=z, metrics={},
                     info={"truncation": z})

    def step(self, state, action):
        x = state.pipeline_state + 0.1 * action
        return state.replace(pipeline_state=x, obs=x + self.shift, reward=-jnp.sum(x * x))


@pytest.mark.slow
def test_training_with_obs_norm_is_invariant_to_shifted_observations():
    """Normalising what the actor acts on and what every update replays makes a run on
    observations shifted by 5 the same run up to rounding; without it the first layer sees
    other inputs and the run goes elsewhere."""
    def final_actor(obs_norm, shift):
        config = make_config(total_steps=144, obs_norm=obs_norm, **TINY)
        trainer = make_trainer(config, Point(shift))
        hyper = config.hyper()
        run = jax.jit(lambda k: trainer.chunk(trainer.init(k, hyper), hyper)[0].params.actor)
        return [layer[k] for layer in run(jax.random.PRNGKey(5)) for k in ("w", "b")]

    gap = lambda a, b: max(float(jnp.max(jnp.abs(x - y))) for x, y in zip(a, b))
    assert gap(final_actor(True, 0.0), final_actor(True, 5.0)) < 1e-4
    assert gap(final_actor(False, 0.0), final_actor(False, 5.0)) > 1e-2


def test_checkpoints_hold_the_statistics(normed_run, tmp_path):
    state = normed_run.end
    save_checkpoint(tmp_path / "c.npz", state, {"chunk": 1})
    with np.load(tmp_path / "c.npz") as data:
        for field in ("mean", "var", "count"):
            for key in (f".obs_stats.{field}", f".params.actor[0]['input_norm'].{field}"):
                np.testing.assert_array_equal(data[key], getattr(state.obs_stats, field))
    loaded, _ = load_checkpoint(tmp_path / "c.npz", state)
    for a, b in zip(loaded.obs_stats, state.obs_stats):
        np.testing.assert_array_equal(a, b)


# ---------------------------------------------------------------------------------- transfer
@pytest.fixture(scope="module")
def normed_source(normed_run, tmp_path_factory):
    """``normed_run`` saved as a run folder of one seed (so its statistics are not the
    prefill's alone): (folder, the saved state, leading seed axis)."""
    run_dir = tmp_path_factory.mktemp("src-normed")
    state = jax.tree_util.tree_map(lambda x: np.asarray(x)[None], normed_run.end)
    save_checkpoint(run_dir / CHECKPOINT, state, {"chunk": 1, "env_steps": 144})
    (run_dir / CONFIG).write_text(json.dumps({"config": normed_run.config.to_dict(), "sweep": {},
                                              "runs": [{"seed": 0}]}))
    return run_dir, state


def _target(algo, source, **kw):
    return make_config("fast", algo=algo, scenario="b", pretrained=str(source),
                       total_steps=64 + 80, **{**TINY, **kw})


def test_a_loaded_source_carries_its_layer_norm_and_its_statistics(normed_source):
    run_dir, state = normed_source
    pre = load_pretrained(run_dir)
    assert ["norm" in layer for layer in pre.actor] == [True, True, False]
    assert ["norm" in layer for layer in pre.critic] == [True, True, False]
    for field in ("mean", "var", "count"):
        saved = getattr(state.obs_stats, field)[0]
        np.testing.assert_array_equal(getattr(pre.actor[0]["input_norm"], field), saved)
        np.testing.assert_array_equal(getattr(pre.critic[0]["input_norm"], field),
                                      np.stack([saved, saved]))


def test_the_frozen_source_acts_on_raw_observations_with_its_own_statistics(normed_source):
    """zero-shot acts with the source's actor exactly as the source acted: its statistics on the
    raw observation, then its layer-normalised network (a float64 NumPy reference)."""
    run_dir, state = normed_source
    config = _target("zero-shot", run_dir)
    trainer = make_trainer(config)
    obs = jax.jit(jax.vmap(trainer.env.reset))(jax.random.split(jax.random.PRNGKey(4), 16)).obs
    params = trainer.agent.init(jax.random.PRNGKey(1))
    got = trainer.agent.act(params, obs, config.hyper())
    actor = jax.tree_util.tree_map(lambda x: x[0], state.params.actor)
    stats = jax.tree_util.tree_map(lambda x: x[0], state.obs_stats)
    x = np.asarray(normalize(stats, obs))
    mean = numpy_mlp(actor, x, True)[:, :2]
    np.testing.assert_allclose(got, np.tanh(mean), atol=1e-5)
    assert not np.allclose(got, np.tanh(numpy_mlp(actor, np.asarray(obs), True)[:, :2]), atol=1e-2)


@pytest.mark.slow
def test_fine_tuning_trains_the_source_networks_and_keeps_their_statistics(normed_source):
    run_dir, state = normed_source
    config = _target("ft-sac", run_dir)
    trainer = make_trainer(config)
    hyper = config.hyper()
    start = jax.jit(trainer.init)(jax.random.PRNGKey(1), hyper)
    end, _ = jax.jit(trainer.chunk)(start, hyper)
    saved = jax.tree_util.tree_map(lambda x: x[0], state.obs_stats)
    twins = jax.tree_util.tree_map(lambda x: np.stack([x, x]), saved)
    for net, want in ((end.params.actor, saved), (end.params.critic, twins)):
        assert ["norm" in layer for layer in net] == [True, True, False]
        for a, b in zip(net[0]["input_norm"], want):
            np.testing.assert_array_equal(a, b)
    assert not np.array_equal(end.params.actor[0]["w"], start.params.actor[0]["w"])
    assert not np.array_equal(end.params.critic[0]["w"], start.params.critic[0]["w"])
    assert end.obs_stats is None  # the target keeps no statistics of its own
