"""lt-sac's simulator: a pure-JAX differential-drive robot with an analytic LiDAR in 6 m arenas.

    import envs
    env = envs.make("b", observation="biom", reward="ibrm")
    state = jax.jit(env.reset)(jax.random.key(0))
    state = jax.jit(env.step)(state, jnp.zeros(2))

``NavEnv`` subclasses ``brax.envs.base.Env`` and is registered with brax as ``lt_sac_nav`` (its
keyword ``scenario`` picks the arena). Options are the fields of ``EnvConfig``.
"""
from envs.brax_api import register_environment
from envs.config import OUTCOMES, SUCCESS, EnvConfig
from envs.nav_env import METRIC_KEYS, NavEnv, SimState, make
from envs.scenarios import NAMES as SCENARIOS

register_environment("lt_sac_nav", NavEnv)

__all__ = ["EnvConfig", "METRIC_KEYS", "NavEnv", "OUTCOMES", "SCENARIOS", "SUCCESS", "SimState",
           "make"]
