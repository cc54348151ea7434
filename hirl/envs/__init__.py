"""hirl's environments, registered with gymnasium under the ``hirl/`` namespace.

=====================================  ===================================================
id                                     what
=====================================  ===================================================
``hirl/PointMass-v0``                  2-D point mass, K goals (``num_goals``), numpy only
``hirl/MultiReacher-v0``               MuJoCo Reacher with N targets (``num_targets``)
``hirl/GripperPusher-v0``              robosuite Panda, block and goal: grasp, then push
``hirl/MultiWalker-v0``                Walker2d-v5: run forward / run backward / jump
``hirl/MultiHumanoid-v0``              Humanoid-v5: run forward / run backward / balance
=====================================  ===================================================

Every env carries its skills' ground truth in ``info`` (see :mod:`hirl.envs.base`).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from typing import Any

import gymnasium as gym

from hirl.envs.base import Expert, MultiSkillEnv, SkillTaskWrapper, skill_info
from hirl.envs.ids import ENV_IDS, env_spec
from hirl.envs.robosuite_noise import silence_startup_notices

silence_startup_notices()  # before robosuite is first imported



def register_envs() -> None:
    """Register hirl's envs with gymnasium (idempotent; done on ``import hirl``)."""
    if "hirl/PointMass-v0" not in gym.registry:
        gym.register(id="hirl/PointMass-v0", entry_point="hirl.envs.pointmass:PointMassEnv")
    if "hirl/MultiReacher-v0" not in gym.registry:
        gym.register(
            id="hirl/MultiReacher-v0",
            entry_point="hirl.envs.reacher:MultiTargetReacherEnv",
            max_episode_steps=50,
        )
    if "hirl/GripperPusher-v0" not in gym.registry:
        # the horizon is the env's own `horizon` kwarg (a truncation); robosuite is imported on make only
        gym.register(id="hirl/GripperPusher-v0", entry_point="hirl.envs.gripper_pusher_gym:GripperPusherEnv")
    if "hirl/MetaWorldDrawer-v0" not in gym.registry:
        # Meta-World (the optional extra) is imported on make only; the horizon is the env's own kwarg
        gym.register(id="hirl/MetaWorldDrawer-v0", entry_point="hirl.envs.metaworld:MetaWorldDrawerEnv")
    if "hirl/MetaWorldReach-v0" not in gym.registry:
        gym.register(id="hirl/MetaWorldReach-v0", entry_point="hirl.envs.metaworld:MetaWorldReachEnv")
    for name, cls in (("MultiWalker", "MultiTaskWalkerEnv"), ("MultiHumanoid", "MultiTaskHumanoidEnv")):
        if f"hirl/{name}-v0" not in gym.registry:
            gym.register(id=f"hirl/{name}-v0", entry_point=f"hirl.envs.locomotion:{cls}", max_episode_steps=1000)


register_envs()


def robosuite_alias(name: str) -> tuple[str, tuple[str, ...], Callable[[dict[str, Any]], dict[str, Any]]] | None:
    """For a robosuite env name hirl defines (as robomimic files record it): the gymnasium id, the
    observation keys in order, and the translation of robosuite env kwargs into gym ones."""
    from hirl.envs.gripper_pusher_spec import ROBOSUITE_NAME

    if name == ROBOSUITE_NAME:
        from hirl.envs.gripper_pusher_gym import from_robosuite_kwargs
        from hirl.envs.gripper_pusher_spec import OBS_KEYS

        return "hirl/GripperPusher-v0", OBS_KEYS, from_robosuite_kwargs
    return None

def make_env(env_id: str, **kwargs: Any) -> gym.Env:
    """``gym.make`` for an env id (:func:`env_spec`) and kwargs a user gave: an id gymnasium does not know, or
    kwargs the env's constructor refuses (its TypeError / ValueError), become one
    :class:`~hirl.errors.ConfigError` naming ``--env`` or ``--env-kwargs`` and the env's own message."""
    from hirl.errors import ConfigError

    spec = env_spec(env_id)
    try:
        return gym.make(spec, **kwargs)
    except (TypeError, ValueError) as exc:
        msg = str(exc).split(" was raised from the environment creator")[0]
        shown = json.dumps(kwargs, default=str)
        raise ConfigError(f"--env-kwargs {shown}: {env_id} refused them: {msg}") from None


def full_task_of(env_id: str) -> dict[str, Any] | None:
    """The env kwargs of an env's chained full task (``FULL_TASK`` on its class: the gripper-pusher's grasp
    then push from the table, the point mass's goal 0 then goal 1), or None where skills are not chained."""
    from gymnasium.envs.registration import load_env_creator

    # read off the env class: building a robosuite env only to look at a class attribute costs ~0.5 s
    entry = env_spec(env_id).entry_point
    cls = load_env_creator(entry) if isinstance(entry, str) else entry
    task = getattr(cls, "FULL_TASK", None)
    return None if task is None else dict(task)


if "robosuite" in sys.modules:  # robosuite already loaded: make robosuite.make("GripperPusher") work too
    import hirl.envs.gripper_pusher  # noqa: F401

__all__ = ["ENV_IDS", "Expert", "MultiSkillEnv", "SkillTaskWrapper", "env_spec", "full_task_of", "make_env",
           "register_envs", "robosuite_alias", "skill_info"]
