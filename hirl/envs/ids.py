"""Env ids as gymnasium takes them: hirl's own, and ``module:EnvId`` for an env a user's module registers."""

from __future__ import annotations

import gymnasium as gym

ENV_IDS = ("hirl/PointMass-v0", "hirl/MultiReacher-v0", "hirl/GripperPusher-v0", "hirl/MultiWalker-v0",
           "hirl/MultiHumanoid-v0")


def env_spec(env_id: str) -> gym.envs.registration.EnvSpec:
    """The registered spec of ``env_id``, as ``gym.make`` finds it: a registered id, or gymnasium's
    ``module:EnvId``, which imports ``module`` (where ``EnvId`` is registered) first. An id a demo file or a
    library recorded resolves the same way. Unknown ids and modules are a :class:`~hirl.errors.ConfigError`."""
    import importlib

    from hirl.errors import ConfigError

    module, _, name = env_id.rpartition(":") if ":" in env_id else ("", "", env_id)
    if module:
        try:
            importlib.import_module(module)
        except ImportError as exc:
            raise ConfigError(f"--env {env_id}: cannot import module {module!r} ({exc}); it must be importable "
                              "from where hirl runs (e.g. on PYTHONPATH) and register its env with "
                              "gymnasium.register") from None
    try:
        return gym.spec(name)
    except gym.error.Error as exc:
        where = f" (module {module} imported)" if module else f" (hirl's envs: {', '.join(ENV_IDS)})"
        raise ConfigError(f"--env {env_id}: {exc}{where}") from None
