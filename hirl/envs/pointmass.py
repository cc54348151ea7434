"""A 2-D point mass with K goals: pure numpy, thousands of steps per second, for learning tests.

The mass starts near the origin; K goals lie on a circle of radius ``goal_radius`` (evenly spaced, or
at random angles with ``random_goals=True``). Every goal is visible in the observation; which one an
expert heads for is not. Skill ``k`` is "reach goal k": its reward is minus the distance to goal k and
it succeeds when the mass ends within ``success_radius`` of it.

Observation: ``[x, y, vx, vy, g1x, g1y, ..., gKx, gKy]``; action: acceleration in ``[-1, 1]^2``.

``start="staged"`` makes the skills' states disjoint, as the gripper-pusher's are (block on the table / in
the hand): skill 0 starts at rest near a home point below the circle's centre, skill ``k > 0`` at rest near
goal ``k - 1``, so the state says which skill is due. A reset draws one of those starts at random;
``reset(options={"start": k})`` picks skill ``k``'s. The chained task then starts at home.

``task="sequence"`` is the toy's chained full task (the gripper-pusher's grasp-then-push in miniature, for
composition tests): visit goal 0, then reach goal 1; the reward is 1 on the step it succeeds
(``info["is_success"]``), ``info["shaped_reward"]`` is minus the distance to the goal due next, and
``terminate_on_success`` ends the episode there. Which goals were visited is not in the observation: the
mass standing at goal 0 is what says that goal 1 is next.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from hirl.envs.base import Expert, check_skill


class PointMassEnv(gym.Env):
    """K-goal point mass (see module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012
    FULL_TASK = {"task": "sequence", "horizon": 60}  # noqa: RUF012
    """The chained task (goal 0, then goal 1), for the manual switch and composition."""

    def __init__(
        self,
        num_goals: int = 2,
        *,
        random_goals: bool = False,
        goal_radius: float = 1.0,
        success_radius: float = 0.5,
        horizon: int = 30,
        dt: float = 0.1,
        damping: float = 0.5,
        accel: float = 3.0,
        task: str | None = None,
        start: str = "origin",
        terminate_on_success: bool = False,
        render_mode: str | None = None,
        render_size: tuple[int, int] = (96, 96),
    ):
        if num_goals < 1:
            raise ValueError(f"num_goals must be >= 1, got {num_goals}")
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        self.num_goals = int(num_goals)
        self.random_goals = bool(random_goals)
        self.goal_radius = float(goal_radius)
        self.success_radius = float(success_radius)
        self.horizon = int(horizon)
        self.dt = float(dt)
        self.damping = float(damping)
        self.accel = float(accel)
        if task not in (None, "sequence"):
            raise ValueError(f"task must be None or 'sequence', got {task!r}")
        if task == "sequence" and num_goals < 2:
            raise ValueError("task='sequence' needs num_goals >= 2")
        self.task = task
        if start not in ("origin", "staged"):
            raise ValueError(f"start must be 'origin' or 'staged', got {start!r}")
        self.start = start
        self.current_start = 0
        self.terminate_on_success = bool(terminate_on_success)
        self._visited = False
        self.render_mode = render_mode
        self.render_size = (int(render_size[0]), int(render_size[1]))
        self.skill_names = tuple(f"goal{k}" for k in range(self.num_goals))
        lim = 2.0 * self.goal_radius + 1.0
        n = 4 + 2 * self.num_goals
        self.observation_space = gym.spaces.Box(-lim * 5, lim * 5, shape=(n,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._pos = np.zeros(2)
        self._vel = np.zeros(2)
        self._goals = self._even_goals()
        self._t = 0

    def _even_goals(self) -> np.ndarray:
        ang = 2 * np.pi * np.arange(self.num_goals) / self.num_goals
        return self.goal_radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)

    @property
    def goals(self) -> np.ndarray:
        """Goal positions, shape ``(K, 2)``."""
        return self._goals.copy()

    @property
    def position(self) -> np.ndarray:
        return self._pos.copy()

    def _obs(self) -> np.ndarray:
        return np.concatenate([self._pos, self._vel, self._goals.ravel()]).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        if self.random_goals:
            ang = rng.uniform(0, 2 * np.pi) + 2 * np.pi * np.arange(self.num_goals) / self.num_goals
            ang = ang + rng.uniform(-0.3, 0.3, size=self.num_goals)
            self._goals = self.goal_radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        else:
            self._goals = self._even_goals()
        self._pos = rng.uniform(-0.1, 0.1, size=2)
        if self.start == "staged":
            stage = (options or {}).get("start")
            if stage is None:
                stage = 0 if self.task == "sequence" else int(rng.integers(self.num_goals))
            if not 0 <= int(stage) < self.num_goals:
                raise ValueError(f"options['start'] must be a skill index 0..{self.num_goals - 1}, got {stage!r}")
            self.current_start = int(stage)
            home = np.array([0.0, -self.goal_radius]) if stage == 0 else self._goals[int(stage) - 1]
            self._pos = self._pos + home
        self._vel = np.zeros(2)
        self._t = 0
        self._visited = False
        return self._obs(), {}

    def _skill_terms(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        dist = np.linalg.norm(self._goals - self._pos, axis=1)
        rewards = -dist - 0.01 * float(np.sum(action**2))
        return rewards, dist < self.success_radius

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        self._vel = (1.0 - self.damping * self.dt) * self._vel + self.accel * self.dt * a
        self._pos = self._pos + self.dt * self._vel
        self._t += 1
        rewards, success = self._skill_terms(a)
        info: dict[str, Any] = {"skill_rewards": rewards, "skill_success": success, "effector": self._pos.copy()}
        reward, terminated = 0.0, False
        if self.task == "sequence":
            done = bool(self._visited and success[1])
            self._visited = self._visited or bool(success[0])
            nxt = self._goals[1] if self._visited else self._goals[0]
            info["is_success"] = done
            info["shaped_reward"] = 1.0 if done else -float(np.linalg.norm(nxt - self._pos)) / self.goal_radius
            reward, terminated = float(done), done and self.terminate_on_success
        truncated = self._t >= self.horizon and not terminated
        return self._obs(), reward, terminated, truncated, info

    def skill_reset_options(self, skill: int) -> dict[str, Any]:
        """Each skill's own start (``start="staged"``); every skill starts alike otherwise."""
        k = check_skill(skill, self.skill_names)
        return {"start": k} if self.start == "staged" else {}

    def make_expert(self, skill: int, rng: np.random.Generator, noise: float = 0.05) -> Expert:
        """A PD controller towards goal ``skill`` whose actions mostly stay inside the bounds."""
        k = check_skill(skill, self.skill_names)
        kp, kd = 1.2, 1.0

        def expert(obs: np.ndarray) -> np.ndarray:
            pos, vel = obs[0:2], obs[2:4]
            goal = obs[4 + 2 * k : 6 + 2 * k]
            a = kp * (goal - pos) - kd * vel + noise * rng.standard_normal(2)
            return np.clip(a, -1.0, 1.0).astype(np.float32)

        return expert

    def render(self):
        """A small top-down image: goals red, mass blue."""
        size = self.render_size[0]
        img = np.full((size, size, 3), 255, np.uint8)
        scale = size / (2.6 * self.goal_radius)

        r = max(2, size // 48)

        def px(p):
            return np.clip((np.asarray(p) * scale + size / 2).astype(int), 0, size - 1)

        for g in self._goals:
            x, y = px(g)
            img[max(y - r, 0) : y + r + 1, max(x - r, 0) : x + r + 1] = (220, 40, 40)
        x, y = px(self._pos)
        img[max(y - r, 0) : y + r + 1, max(x - r, 0) : x + r + 1] = (30, 60, 220)
        return np.ascontiguousarray(img[::-1])
