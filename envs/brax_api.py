"""brax's ``Env`` API (``Env``, ``State``, the environment registry), imported once, quietly.

Any import from ``brax.envs`` runs ``brax/envs/__init__.py``, which imports every brax env and with
them ``mujoco.mjx``, whose optional GPU backend prints "Failed to import warp: ..." and "Failed to
import mujoco_warp: ..." to stdout whenever the ``warp`` package is absent (always on a CPU
machine). Those two lines are dropped here; anything else the import prints passes through.
Everything in lt-sac takes brax's API from this module.
"""
import contextlib
import io

_printed = io.StringIO()
with contextlib.redirect_stdout(_printed):
    from brax.envs import register_environment
    from brax.envs.base import Env, State

WARP_NOTICES = ("Failed to import warp:", "Failed to import mujoco_warp:")
for _line in _printed.getvalue().splitlines():
    if not _line.startswith(WARP_NOTICES):
        print(_line)

__all__ = ["Env", "State", "register_environment"]
