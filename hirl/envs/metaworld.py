"""Meta-World v3 tasks as multi-skill envs (the optional extra: ``pip install metaworld``; docs/envs.md).

Meta-World's own scene, physics, scripted policies and success tests; hirl adds the multi-skill protocol
(``skill_names``, ``make_expert``, ground truth in ``info``) around them.

``hirl/MetaWorldDrawer-v0``: the drawer of ``drawer-open-v3``, two skills in one scene where the state
decides which applies, as the gripper-pusher's grasp and push do:

- ``open``: from the drawer closed, pull it open. Its test is Meta-World's ``drawer-open-v3`` success
  (``info["success"]`` of the env's own step).
- ``close``: from the drawer open (the ``open`` expert's own end: a reset runs it until the drawer is open, so
  the hand starts at the handle), push it shut. Its test is ``drawer-close-v3``'s: the handle within
  ``CLOSE_RADIUS`` (its 0.04 + 0.015) of where it was with the drawer shut.

The scene (the drawer's place on the table) is one of Meta-World's 50 ``MT1`` tasks of ``drawer-open-v3``,
drawn by the reset's seed. The observation is Meta-World's 39 floats with the goal's 3 zeroed, as a
partially observable Meta-World env shows them. The experts are Meta-World's ``SawyerDrawerOpenV3Policy`` and
``SawyerDrawerCloseV3Policy`` with Gaussian noise from the given rng. Each skill's reward is how far the
handle is from its shut place (``open``: plus, ``close``: minus). The env's reward is 0; the full task
(``FULL_TASK``: open, then close, from the drawer shut) pays 1 on the step it succeeds.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Callable, Iterator
from typing import Any

import gymnasium as gym
import numpy as np

from hirl.envs.base import Expert, check_skill
from hirl.errors import HirlError

CLOSE_RADIUS = 0.055
"""drawer-close-v3's success radius around the handle's shut position (its TARGET_RADIUS 0.04 + 0.015)."""


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Meta-World's warnings off (its policies' "Constant(s) may be too high": they clip, as the env does)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


def _noisy(policy: Any, rng: np.random.Generator, noise: float, obs_for: Callable[[np.ndarray], np.ndarray]
           ) -> Expert:
    """A Meta-World scripted ``policy`` as an expert: it acts on ``obs_for(obs)``, with Gaussian noise from
    ``rng``, clipped to the action box."""

    def expert(obs: np.ndarray) -> np.ndarray:
        with _quiet():
            a = np.asarray(policy.get_action(obs_for(obs)), np.float64)
        return np.clip(a + noise * rng.standard_normal(a.shape), -1.0, 1.0).astype(np.float32)

    return expert


def _metaworld() -> Any:
    try:
        import metaworld
    except ImportError as exc:
        raise HirlError(f"the Meta-World envs need the metaworld package ({exc}); install it: pip install "
                        "metaworld (docs/envs.md, 'Meta-World')") from None
    return metaworld


def _hide_goal(obs: np.ndarray) -> np.ndarray:
    """Meta-World's observation with its last 3 floats (the goal's position) zeroed."""
    out = np.array(obs, np.float64)
    out[36:39] = 0.0
    return out


class MetaWorldDrawerEnv(gym.Env):
    """Open and close Meta-World's drawer (see the module docstring)."""

    metadata = {"render_modes": [], "render_fps": 80}  # noqa: RUF012
    FULL_TASK = {"task": "open_close", "horizon": 300}  # noqa: RUF012
    """The chained task: from the drawer shut, open it, then shut it."""

    def __init__(self, *, horizon: int = 150, task: str | None = None, start: str = "mixed",
                 terminate_on_success: bool = False, open_steps: int = 200):
        mw = _metaworld()
        if task not in (None, "open_close"):
            raise ValueError(f"task must be None or 'open_close', got {task!r}")
        if start not in ("mixed", "open", "close"):
            raise ValueError(f"start must be 'mixed', 'open' or 'close', got {start!r}")
        with _quiet():
            self._bench = mw.MT1("drawer-open-v3", seed=0)
            self._env = self._bench.train_classes["drawer-open-v3"]()
        from metaworld.policies import SawyerDrawerCloseV3Policy, SawyerDrawerOpenV3Policy

        self._policies = (SawyerDrawerOpenV3Policy(), SawyerDrawerCloseV3Policy())
        self.horizon, self.task, self.start = int(horizon), task, start
        self.terminate_on_success, self.open_steps = bool(terminate_on_success), int(open_steps)
        self.skill_names = ("open", "close")
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(39,), dtype=np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self._shut = np.zeros(3)
        self._opened = False
        self._t = 0
        self.current_start = 0

    # -- the protocol ---------------------------------------------------------------------------------------
    def skill_reset_options(self, skill: int) -> dict[str, Any]:
        return {"start": self.skill_names[check_skill(skill, self.skill_names)]}

    def make_expert(self, skill: int, rng: np.random.Generator, noise: float = 0.05) -> Expert:
        """Meta-World's scripted policy of ``skill``, with Gaussian action noise drawn from ``rng``."""
        policy = self._policies[check_skill(skill, self.skill_names)]
        return _noisy(policy, rng, noise, lambda obs: np.asarray(obs, np.float64))

    # -- gymnasium ------------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        start = (options or {}).get("start")
        if self.task == "open_close":
            start = "open"
        elif start is None:
            start = self.start if self.start != "mixed" else ("open", "close")[int(rng.integers(2))]
        if start not in self.skill_names:
            raise ValueError(f"options['start'] must be one of {self.skill_names}, got {start!r}")
        with _quiet():
            self._env.set_task(self._bench.train_tasks[int(rng.integers(len(self._bench.train_tasks)))])
            obs, _ = self._env.reset(seed=int(rng.integers(2**31)))
        self._shut = np.asarray(obs[4:7], np.float64).copy()
        if start == "close":  # the open expert's own end: the drawer open, the hand at its handle
            opener = self._policies[0]
            with _quiet():
                for _ in range(self.open_steps):
                    obs, _, _, _, info = self._env.step(opener.get_action(obs))
                    if info["success"]:
                        break
                else:
                    raise RuntimeError("drawer-open-v3's expert did not open the drawer for the close start")
        self.current_start = self.skill_names.index(start)
        self._opened = False
        self._t = 0
        return _hide_goal(obs), {}

    def _success(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        shut = float(np.linalg.norm(np.asarray(obs[4:7], np.float64) - self._shut)) <= CLOSE_RADIUS
        return np.array([bool(info["success"]), shut])

    def step(self, action):
        a = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
        with _quiet():
            obs, _, _, _, mw_info = self._env.step(a)
        self._t += 1
        success = self._success(obs, mw_info)
        out = float(np.linalg.norm(np.asarray(obs[4:7], np.float64) - self._shut))  # how far the drawer is open
        info: dict[str, Any] = {"skill_success": success, "skill_rewards": np.array([out, -out]),
                                "effector": np.asarray(obs[0:2], np.float64)}
        reward, terminated = 0.0, False
        if self.task == "open_close":
            done = bool(self._opened and success[1])
            self._opened = self._opened or bool(success[0])
            info["is_success"] = done
            info["shaped_reward"] = 1.0 if done else (0.5 if self._opened else 0.0)
            reward, terminated = float(done), done and self.terminate_on_success
        truncated = self._t >= self.horizon and not terminated
        return _hide_goal(obs), reward, terminated, truncated, info

    def close(self) -> None:
        self._env.close()


REACH_RADIUS = 0.05
"""reach-v3's success radius: the gripper's centre within this of the goal."""


class MetaWorldReachEnv(gym.Env):
    """``hirl/MetaWorldReach-v0``: Meta-World's ``reach-v3`` with ``num_goals`` fixed goals, one skill each, the
    Reacher's analogue. Every episode starts from Meta-World's own start of one scene (its first ``MT1`` task);
    the goals are those of ``num_goals`` of its 50 tasks, picked farthest apart (from the first). The learner sees
    Meta-World's 39 floats with the goal and the (unused) puck zeroed: nothing says which goal is due. Skill
    ``k``'s expert is Meta-World's ``SawyerReachV3Policy`` given goal ``k``, with Gaussian noise from the rng;
    its test is reach-v3's (the gripper's centre, the first 3 floats, within ``REACH_RADIUS`` of goal ``k``), and
    its reward minus that distance. The env's reward is 0."""

    metadata = {"render_modes": [], "render_fps": 80}  # noqa: RUF012

    def __init__(self, num_goals: int = 3, *, horizon: int = 100):
        mw = _metaworld()
        if num_goals < 1:
            raise ValueError(f"num_goals must be >= 1, got {num_goals}")
        with _quiet():
            self._bench = mw.MT1("reach-v3", seed=0)
            self._env = self._bench.train_classes["reach-v3"]()
            goals = []
            for task in self._bench.train_tasks:  # each task's goal, read from the observation
                self._env.set_task(task)
                goals.append(np.asarray(self._env.reset(seed=0)[0][36:39], np.float64))
        from metaworld.policies import SawyerReachV3Policy

        pool, picked = np.stack(goals), [0]
        while len(picked) < num_goals:  # farthest-point: each next goal the one farthest from those picked
            picked.append(int(np.argmax(np.min(np.linalg.norm(pool[:, None] - pool[picked][None], axis=-1), 1))))
        self.goals = pool[picked]
        self._policy = SawyerReachV3Policy()
        self.horizon = int(horizon)
        self.skill_names = tuple(f"goal{k}" for k in range(num_goals))
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(39,), dtype=np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self._t = 0

    def make_expert(self, skill: int, rng: np.random.Generator, noise: float = 0.05) -> Expert:
        goal = self.goals[check_skill(skill, self.skill_names)]

        def with_goal(obs: np.ndarray) -> np.ndarray:
            o = np.array(obs, np.float64)
            o[36:39] = goal
            return o

        return _noisy(self._policy, rng, noise, with_goal)

    def _observe(self, obs: np.ndarray) -> np.ndarray:
        out = _hide_goal(obs)
        out[4:18] = 0.0  # the puck (position, orientation) and the second object's slots: reach-v3 does not use them
        out[22:36] = 0.0  # the same, of the previous frame
        return out

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        with _quiet():
            self._env.set_task(self._bench.train_tasks[0])
            obs, _ = self._env.reset(seed=int(self.np_random.integers(2**31)))
        self._t = 0
        return self._observe(obs), {}

    def step(self, action):
        with _quiet():
            obs, _, _, _, _ = self._env.step(np.clip(np.asarray(action, np.float64), -1.0, 1.0))
        self._t += 1
        dist = np.linalg.norm(self.goals - np.asarray(obs[0:3], np.float64), axis=1)
        info = {"skill_success": dist <= REACH_RADIUS, "skill_rewards": -dist,
                "effector": np.asarray(obs[0:2], np.float64)}
        return self._observe(obs), 0.0, False, self._t >= self.horizon, info

    def close(self) -> None:
        self._env.close()
