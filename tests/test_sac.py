"""SAC on probe environments whose optimum is known, and the terminated / truncated split.

The probe is a one-step bandit: the observation is constant, every step ends the episode as
*terminated*, and the reward is ``-(a0 - 0.5)^2 - (a1 + 0.3)^2``. The critic's target is then
exactly the reward (``1 - terminated = 0`` removes the bootstrap and its entropy term), so
``Q(s, a) -> r(a)`` and in particular ``Q(s, a*) -> 0``; the actor's deterministic action must
approach ``a* = (0.5, -0.3)`` (the entropy bonus only widens the policy around it).
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State

import envs
from lt_sac.config import make_config
from lt_sac.policy import deterministic_action
from lt_sac.sac import critic_apply, gaussian_agent, sac_init, sac_update
from lt_sac.trainer import _transition, make_train, make_trainer
from conftest import Bandit

BANDIT = Bandit()



CONFIG = dict(hidden=(32, 32), num_envs=4, batch_size=64, buffer_size=4096, learning_starts=256,
              chunk_iterations=500, total_steps=256 + 4 * 2000)


@pytest.fixture(scope="module")
def bandit_run():
    config = make_config(**CONFIG)
    train = jax.jit(make_train(config, BANDIT))
    return config, train(jax.random.PRNGKey(0))


def test_bandit_learns_the_optimal_action(bandit_run):
    config, (state, metrics) = bandit_run
    assert metrics["critic_loss"].shape == (config.num_chunks,)
    action = np.asarray(deterministic_action(state.params.actor, jnp.ones(1)))
    np.testing.assert_allclose(action, BANDIT.target, atol=0.05)
    # The temperature falls while the entropy is above its target -dim(A) = -2, and the entropy
    # falls towards it.
    entropy = np.asarray(metrics["entropy"])
    assert entropy[0] > entropy[-1] > -2.5
    assert float(jnp.exp(state.params.log_alpha)) < 0.5 * config.init_alpha
    assert int(state.iteration) == config.num_chunks * config.chunk_iterations
    assert int(state.buffer.size) == min(config.prefill_iterations * 4 + int(state.iteration) * 4,
                                         config.buffer_size)


def test_the_temperature_follows_each_swept_target_entropy():
    """The temperature moves towards the target entropy ``target_entropy_per_dim * dim(A)`` from
    either side: two targets vmapped in one compile, one below the policy's entropy in its first
    chunk (about 0.25: the temperature falls and the policy narrows, still on its way after these
    2000 iterations) and one above it (the temperature rises and holds the entropy at 0.6)."""
    config = make_config(**CONFIG)
    per_dim = jnp.array([-1.0, 0.3])
    hyper = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, per_dim.shape), config.hyper())
    hyper = hyper._replace(target_entropy_per_dim=per_dim)
    train = jax.jit(jax.vmap(make_train(config, BANDIT)))
    state, metrics = train(jax.random.split(jax.random.PRNGKey(3), 2), hyper)
    entropy = np.asarray(metrics["entropy"])
    alpha = np.exp(np.asarray(state.params.log_alpha))
    assert alpha[0] < config.init_alpha < alpha[1]
    assert entropy[0, -1] < entropy[0, 0] - 0.5 and entropy[0, -1] > -2.5
    np.testing.assert_allclose(entropy[1, -1], 0.6, atol=0.15)


def test_bandit_critic_learns_the_reward(bandit_run):
    _, (state, _) = bandit_run
    # Q(s, a*) = r(a*) = 0 exactly in expectation; both twins, and the Polyak targets too.
    actions = np.array([BANDIT.target, [0.3, -0.1], [0.0, 0.0], [0.7, -0.5]])
    obs = jnp.ones((len(actions), 1))
    q = np.asarray(critic_apply(state.params.critic, obs, jnp.asarray(actions, jnp.float32)))
    np.testing.assert_allclose(q[:, 0], 0.0, atol=0.02)
    np.testing.assert_allclose(q, np.broadcast_to(BANDIT.value(actions), q.shape), atol=0.04)
    q_target = np.asarray(critic_apply(state.params.target_critic, obs[:1],
                                       jnp.asarray(actions[:1], jnp.float32)))
    np.testing.assert_allclose(q_target, 0.0, atol=0.05)


def test_truncated_transitions_never_train_the_critic():
    """Every step of this bandit ends by timeout, so every stored transition has s' from the next
    episode and is left out of the critic loss: the critic stays at its initialisation (Adam with
    zero gradients from the start does not move), while the actor and temperature still learn."""
    config = make_config(**{**CONFIG, "total_steps": 256 + 4 * 50, "chunk_iterations": 50})
    trainer = make_trainer(config, Bandit(truncate=True))
    hyper = config.hyper()
    state0 = jax.jit(trainer.init)(jax.random.PRNGKey(1), hyper)
    assert float(jnp.min(state0.buffer.data["truncated"][: int(state0.buffer.size)])) == 1.0
    assert float(jnp.max(state0.buffer.data["terminated"])) == 0.0
    state, metrics = jax.jit(trainer.chunk)(state0, hyper)
    assert float(metrics["critic_loss"]) == 0.0
    for a, b in zip(jax.tree_util.tree_leaves(state.params.critic),
                    jax.tree_util.tree_leaves(state0.params.critic)):
        np.testing.assert_array_equal(a, b)
    moved = [not np.array_equal(a, b) for a, b in zip(jax.tree_util.tree_leaves(state.params.actor),
                                                      jax.tree_util.tree_leaves(state0.params.actor))]
    assert all(moved)
    assert float(state.params.log_alpha) != float(state0.params.log_alpha)


# ------------------------------------------------------------------------------ unit: _transition
def _state(obs, reward, done, info):
    return State(pipeline_state=None, obs=jnp.asarray(obs, jnp.float32),
                 reward=jnp.asarray(reward, jnp.float32), done=jnp.asarray(done, jnp.float32),
                 metrics={}, info=info)


def test_transition_splits_done_into_terminated_and_truncated():
    before = _state(np.zeros((4, 2)), np.zeros(4), np.zeros(4), {})
    # done, truncation: running / goal or collision / timeout / (truncation flag while running)
    done = np.array([0.0, 1.0, 1.0, 0.0])
    trunc = np.array([0.0, 0.0, 1.0, 1.0])
    after = _state(np.ones((4, 2)), np.arange(4), done, {"truncation": jnp.asarray(trunc)})
    t = _transition(before, jnp.zeros((4, 2)), after)
    np.testing.assert_array_equal(t["terminated"], [0, 1, 0, 0])
    np.testing.assert_array_equal(t["truncated"], [0, 0, 1, 0])
    np.testing.assert_array_equal(t["reward"], np.arange(4))
    np.testing.assert_array_equal(t["next_obs"], np.ones((4, 2)))
    np.testing.assert_array_equal(t["obs"], np.zeros((4, 2)))
    # An env without info["truncation"]: every end is terminal.
    t = _transition(before, jnp.zeros((4, 2)), _state(np.ones((4, 2)), np.zeros(4), done, {}))
    np.testing.assert_array_equal(t["terminated"], done)
    np.testing.assert_array_equal(t["truncated"], 0)


def test_nav_env_timeout_is_a_truncation():
    env = envs.make("a", time_limit=1.0, episode_pairs=64)  # 5 steps at dt = 0.2
    assert env.config.max_steps == 5
    reset = jax.jit(env.reset)
    step = jax.jit(env.step)
    state = reset(jax.random.PRNGKey(0))
    still = jnp.array([-1.0, 0.0])  # v = 0, w = 0: the robot stands still, nothing ends early
    for k in range(5):
        nxt = step(state, still)
        t = _transition(state, still, nxt)
        if k < 4:
            assert float(nxt.done) == 0.0 and float(t["terminated"]) == 0.0
        state = nxt
    assert float(nxt.done) == 1.0
    assert float(t["truncated"]) == 1.0 and float(t["terminated"]) == 0.0


# ------------------------------------------------------------------------------ unit: sac_update
OBS, ACT = 3, 2


@pytest.fixture(scope="module")
def sac_setup():
    config = make_config(hidden=(16, 16), gamma=0.9)
    agent = gaussian_agent(OBS, ACT, config.hidden)
    hyper = config.hyper()
    @jax.jit
    def init(key):
        params, opt = sac_init(key, agent, OBS, ACT, config.hidden, hyper)
        # Targets differ from the critics, so that the bootstrap is not Q(s', .) of the same net.
        return params._replace(target_critic=jax.tree_util.tree_map(
            lambda x: x * 1.3 + 0.05, params.target_critic)), opt

    params, opt = init(jax.random.PRNGKey(0))
    update = jax.jit(lambda p, o, b, k: sac_update(p, o, b, k, hyper, agent))
    return params, opt, update, hyper, agent


q_of = jax.jit(critic_apply)


def _batch(key, n, terminated, truncated, reward=None):
    k = jax.random.split(key, 4)
    return {"obs": jax.random.normal(k[0], (n, OBS)),
            "action": jax.random.uniform(k[1], (n, ACT), minval=-1, maxval=1),
            "reward": jax.random.normal(k[2], (n,)) if reward is None else jnp.asarray(reward),
            "next_obs": jax.random.normal(k[3], (n, OBS)),
            "terminated": jnp.asarray(terminated, jnp.float32),
            "truncated": jnp.asarray(truncated, jnp.float32)}


def test_all_truncated_batch_leaves_the_critic_unchanged(sac_setup):
    params, opt, update, _, _ = sac_setup
    batch = _batch(jax.random.PRNGKey(1), 8, np.zeros(8), np.ones(8), reward=1e6 * np.ones(8))
    new, new_opt, diag = update(params, opt, batch, jax.random.PRNGKey(2))
    assert float(diag["critic_loss"]) == 0.0
    for a, b in zip(jax.tree_util.tree_leaves(new.critic), jax.tree_util.tree_leaves(params.critic)):
        np.testing.assert_array_equal(a, b)
    assert int(new_opt.critic.step) == 1
    assert not np.array_equal(new.actor[0]["w"], params.actor[0]["w"])  # the actor still learns


def test_truncated_transitions_are_left_out_of_the_critic_loss(sac_setup):
    params, opt, update, _, _ = sac_setup
    kept = _batch(jax.random.PRNGKey(3), 4, np.ones(4), np.zeros(4))
    junk = _batch(jax.random.PRNGKey(4), 4, np.zeros(4), np.ones(4), reward=1e6 * np.ones(4))
    mixed = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), kept, junk)
    new_mixed, _, d_mixed = update(params, opt, mixed, jax.random.PRNGKey(5))
    new_kept, _, d_kept = update(params, opt, kept, jax.random.PRNGKey(5))
    # The kept half is terminal, so its targets do not depend on the sampled next actions.
    assert float(d_mixed["critic_loss"]) == pytest.approx(float(d_kept["critic_loss"]), rel=1e-6)
    for a, b in zip(jax.tree_util.tree_leaves(new_mixed.critic),
                    jax.tree_util.tree_leaves(new_kept.critic)):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)


def test_terminal_target_is_the_reward(sac_setup):
    params, opt, update, _, _ = sac_setup
    batch = _batch(jax.random.PRNGKey(6), 16, np.ones(16), np.zeros(16))
    _, _, diag = update(params, opt, batch, jax.random.PRNGKey(7))
    q = np.asarray(q_of(params.critic, batch["obs"], batch["action"]), np.float64)
    expected = np.mean(np.sum((q - np.asarray(batch["reward"])[None]) ** 2, axis=0))
    assert float(diag["critic_loss"]) == pytest.approx(expected, rel=1e-5)
    # ... whatever the next observation.
    other = dict(batch, next_obs=100.0 * batch["next_obs"])
    _, _, diag2 = update(params, opt, other, jax.random.PRNGKey(7))
    assert float(diag2["critic_loss"]) == pytest.approx(float(diag["critic_loss"]), rel=1e-6)


def _soft_td_loss(params, agent, hyper, batch, key, discount):
    """The critic loss of a non-terminal ``batch`` in NumPy: sum over the twins of the mean
    squared error to y = r + discount (min Q'(s', a') - alpha log pi(a'|s')), a' drawn as the
    update draws it from ``key``; ``discount`` a scalar or one per transition."""
    k_next, _ = jax.random.split(key)
    a_next, logp_next = jax.jit(agent.sample)(params.actor, batch["next_obs"], k_next, hyper)
    q_next = np.min(np.asarray(q_of(params.target_critic, batch["next_obs"], a_next)), axis=0)
    alpha = float(np.exp(params.log_alpha))
    y = np.asarray(batch["reward"]) + discount * (q_next - alpha * np.asarray(logp_next))
    q = np.asarray(q_of(params.critic, batch["obs"], batch["action"]))
    return np.mean(np.sum((q - y[None]) ** 2, axis=0))


def test_nonterminal_target_bootstraps_with_the_soft_value(sac_setup):
    """Neither terminated nor truncated (a mid-episode step, or a timeout whose s' is still the
    same episode): y = r + gamma (min Q'(s', a') - alpha log pi(a'|s'))."""
    params, opt, update, hyper, agent = sac_setup
    batch = _batch(jax.random.PRNGKey(8), 16, np.zeros(16), np.zeros(16))
    key = jax.random.PRNGKey(9)
    _, _, diag = update(params, opt, batch, key)
    expected = _soft_td_loss(params, agent, hyper, batch, key, discount=0.9)
    assert float(diag["critic_loss"]) == pytest.approx(expected, rel=1e-5)
    # Marking the same batch terminal changes the loss: the bootstrap is really there.
    terminal = dict(batch, terminated=jnp.ones(16))
    _, _, diag_t = update(params, opt, terminal, key)
    assert abs(float(diag_t["critic_loss"]) - float(diag["critic_loss"])) > 1e-3


def test_nstep_target_discounts_the_bootstrap_by_gamma_to_the_steps(sac_setup):
    """A batch with ``steps``: y = r + gamma^steps (min Q'(s', a') - alpha log pi(a'|s'))."""
    params, opt, update, hyper, agent = sac_setup
    steps = jnp.asarray(np.tile([1.0, 2.0, 3.0, 0.0], 4))
    batch = dict(_batch(jax.random.PRNGKey(10), 16, np.zeros(16), np.zeros(16)), steps=steps)
    key = jax.random.PRNGKey(11)
    _, _, diag = update(params, opt, batch, key)
    expected = _soft_td_loss(params, agent, hyper, batch, key, discount=0.9 ** np.asarray(steps))
    assert float(diag["critic_loss"]) == pytest.approx(expected, rel=1e-5)
    # steps = 1 everywhere is the one-step update.
    ones = dict(batch, steps=jnp.ones(16))
    plain = {k: v for k, v in batch.items() if k != "steps"}
    np.testing.assert_allclose(update(params, opt, ones, key)[2]["critic_loss"],
                               update(params, opt, plain, key)[2]["critic_loss"], rtol=1e-6)


@pytest.fixture(scope="module")
def gated_update(sac_setup):
    _, _, _, hyper, agent = sac_setup
    return jax.jit(lambda p, o, b, k, flag: sac_update(p, o, b, k, hyper, agent,
                                                       update_actor=flag))


def test_skipped_actor_step_leaves_actor_and_temperature_exactly(sac_setup, gated_update):
    params, opt, update, _, _ = sac_setup
    batch = _batch(jax.random.PRNGKey(12), 16, np.zeros(16), np.zeros(16))
    key = jax.random.PRNGKey(13)
    new, new_opt, diag = gated_update(params, opt, batch, key, jnp.bool_(False))
    for before, after in ((params.actor, new.actor), (opt.actor, new_opt.actor),
                          (params.log_alpha, new.log_alpha), (opt.alpha, new_opt.alpha)):
        for a, b in zip(jax.tree_util.tree_leaves(before), jax.tree_util.tree_leaves(after)):
            np.testing.assert_array_equal(a, b)
    assert int(new_opt.critic.step) == 1 and int(new_opt.actor.step) == 0
    assert not np.array_equal(new.critic[0]["w"], params.critic[0]["w"])
    assert not np.array_equal(new.target_critic[0]["w"], params.target_critic[0]["w"])
    assert all(np.isnan(float(diag[k])) for k in ("actor_loss", "alpha_loss", "entropy"))
    assert np.isfinite(float(diag["critic_loss"]))
    # Taken, the gated step is the ungated update.
    taken = gated_update(params, opt, batch, key, jnp.bool_(True))
    plain = update(params, opt, batch, key)
    for a, b in zip(jax.tree_util.tree_leaves(taken[:2]), jax.tree_util.tree_leaves(plain[:2])):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
