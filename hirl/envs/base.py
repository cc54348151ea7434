"""What every hirl environment offers beyond gymnasium: named skills, scripted experts and scoring.

A *multi-skill* env is an ordinary gymnasium env whose step ``info`` also carries the ground truth of
each skill, for scoring only:

- ``info["skill_rewards"]``: float array of shape ``(num_skills,)``, the reward each skill's task would
  have paid for this step;
- ``info["skill_success"]``: bool array of shape ``(num_skills,)``, whether each skill's success test
  holds after this step;
- ``info["effector"]``: the xy position of what moves (point, fingertip, gripper), for figures.

The env's own ``reward`` is its full task's where it has one (the gripper-pusher pays 1 per step with the
block in the goal; composition learns from it) and 0 where it is a mixture with no single task. Discovery
never sees it, nor ``info``, nor an end of episode on a success test: its training envs are built behind
:class:`hirl.options.imitation.ImitationGate`. :class:`SkillTaskWrapper` turns the env into the labelled
single-skill task (reward of skill ``k``, one-hot ``k`` in the observation), which is how experts are trained
with RL and how the labelled upper bound is measured. The protocol in full: docs/envs.md.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from hirl.errors import HirlError

Expert = Callable[[np.ndarray], np.ndarray]
"""A policy for one skill: observation in, action out (already inside the action space)."""


@runtime_checkable
class MultiSkillEnv(Protocol):
    """The protocol an (unwrapped) hirl env implements."""

    skill_names: tuple[str, ...]

    def make_expert(self, skill: int, rng: np.random.Generator) -> Expert:
        """A scripted (or trained) expert for ``skill`` that draws its noise from ``rng``."""
        ...

# Optional: ``skill_reset_options(skill) -> dict``, the reset options of the skill's own start (the
# gripper-pusher grasps from the table and pushes from the block in hand). Demo collection and scoring
# use it when present; without it every skill starts from the env's ordinary reset.


def skill_info(env: gym.Env) -> MultiSkillEnv:
    """The unwrapped env as a :class:`MultiSkillEnv`, or a :class:`~hirl.errors.ConfigError` naming the env and
    what it lacks."""
    from hirl.errors import ConfigError

    base = env.unwrapped
    if not isinstance(base, MultiSkillEnv):
        spec = getattr(env, "spec", None)
        name = spec.id if spec is not None else type(base).__name__
        raise ConfigError(
            f"--env {name}: {type(base).__name__} is not a hirl multi-skill env (it needs `skill_names` and "
            "`make_expert(skill, rng)`: docs/envs.md); use one of hirl's envs or adapt yours")
    return base


def check_skill(skill: int, names: tuple[str, ...]) -> int:
    if not 0 <= int(skill) < len(names):
        raise ValueError(f"skill {skill} out of range: this env has {len(names)} skills {list(names)}")
    return int(skill)


class SkillTaskWrapper(gym.Wrapper):
    """The labelled single-skill task: reward of skill ``k`` and, optionally, one-hot ``k`` in the obs.

    With ``skill=None`` a skill is drawn uniformly at every reset (the labelled *mixture*, whose
    observation says which skill is asked for).
    """

    def __init__(self, env: gym.Env, skill: int | None = None, *, label_in_obs: bool = True):
        super().__init__(env)
        names = skill_info(env).skill_names
        self.num_skills = len(names)
        self.fixed_skill = None if skill is None else check_skill(skill, names)
        self.label_in_obs = label_in_obs
        self.skill = self.fixed_skill if self.fixed_skill is not None else 0
        box = env.observation_space
        assert isinstance(box, gym.spaces.Box)
        if label_in_obs:
            low = np.concatenate([box.low, np.zeros(self.num_skills, box.dtype)])
            high = np.concatenate([box.high, np.ones(self.num_skills, box.dtype)])
            self.observation_space = gym.spaces.Box(low, high, dtype=box.dtype)  # type: ignore[assignment]

    def _obs(self, obs: np.ndarray) -> np.ndarray:
        if not self.label_in_obs:
            return obs
        onehot = np.zeros(self.num_skills, obs.dtype)
        onehot[self.skill] = 1
        return np.concatenate([obs, onehot])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        if self.fixed_skill is None:
            self.skill = int(self.env.unwrapped.np_random.integers(self.num_skills))
        info["skill"] = self.skill
        return self._obs(obs), info

    def step(self, action):
        obs, _, terminated, truncated, info = self.env.step(action)
        reward = float(info["skill_rewards"][self.skill])
        info["skill"] = self.skill
        info["is_success"] = bool(info["skill_success"][self.skill])
        return self._obs(obs), reward, terminated, truncated, info


def run_expert(env: gym.Env, skill: int, rng: np.random.Generator, *, seed: int | None = None) -> dict[str, Any]:
    """One episode of ``skill``'s expert from the skill's own start (``skill_reset_options`` where the env
    has it); returns the last step's ``info``."""
    base = skill_info(env)
    opts = base.skill_reset_options(skill) if hasattr(base, "skill_reset_options") else None
    obs, info = env.reset(seed=seed, options=opts)
    expert = base.make_expert(skill, rng)
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(expert(obs))
        done = terminated or truncated
    return info


class NothingToScore(HirlError):
    """The env reports no ground truth (``info["skill_success"]`` and ``info["skill_rewards"]``): a library
    trained on it is a library, but there is nothing to score it against."""


def check_ground_truth(make_env: Any, env_id: str) -> None:
    """A :class:`NothingToScore` unless one step of the env reports every skill's success and reward."""
    env = make_env()
    try:
        env.reset(seed=0)
        info = env.step(env.action_space.sample())[4]
    finally:
        env.close()
    missing = [k for k in ("skill_success", "skill_rewards") if k not in info]
    if missing:
        raise NothingToScore(f"{env_id} reports no {' or '.join(missing)} in its step info: there is no ground truth "
                             "to score the options against (docs/envs.md)")
