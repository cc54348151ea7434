"""The paper's multi-target Reacher: gymnasium's 2-link MuJoCo arm with N targets at random positions.

Every target is visible in the observation; which one to reach is not.

Where the targets go (``placement``):

- ``"sectors"`` (default): target j at a random radius and a random angle inside its own angular sector
  ``[2 pi j / N, 2 pi (j + 1) / N)`` (with a margin), anew every episode. Positions are random, and
  "target j" still means the same kind of motion in every episode, so the skills are identifiable
  from unlabelled pairs.
- ``"uniform"``: anywhere in the disc, anew every episode. Then "target j" is only an index in the
  observation: "reach target 0" and "reach the nearer target" explain the same unlabelled data equally
  well (both split it in halves of expert-like motions), so no unsupervised method can be expected to
  recover the index labels; kept for experiments.
- ``"fixed"``: one layout drawn from ``layout_seed`` and kept for every episode (the paper's figures
  show one set of targets per panel). Skill ``j`` is "reach target j":
its reward is Reacher-v5's (minus the fingertip distance, minus 0.1 times the squared torque) and it
succeeds when the fingertip ends within ``success_radius`` (0.03 m) of target j.

Two ways of reaching (``styles="direct+tucked"``, for the paper's Fig. 4 right): every target then has
two skills, ``target{j}/direct`` (the expert turns the arm with the forearm out, the fingertip sweeps the
outer arc) and ``target{j}/tucked`` (it folds the forearm in while the shoulder turns and unfolds near
the target, the fingertip passes close to the base). Both are scored by the same end test, and the style
by the fingertip's smallest distance from the base over the episode so far (below ``tuck_radius``: tucked).
Use it with targets far from the base (``min_target_radius`` >= 0.15), where the direct path stays outside,
and with ``placement="fixed"`` for discovery: with a new target every episode, "tucked for targets on the
left, direct on the right" explains unlabelled demos as well as "always tucked", and intentions then
split by scene and style, not by style.

Observation (``8 + 4N`` floats): ``cos q (2), sin q (2), dq (2), fingertip xy (2)``, then for each
target its ``xy`` (2N) and the vector ``fingertip - target`` (2N). Action: two torques in ``[-1, 1]``.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv

from hirl.envs.base import Expert, check_skill

ASSET = Path(__file__).parent / "assets" / "multi_reacher.xml"
LINK1, LINK2 = 0.1, 0.11
_COLORS = [
    "0.9 0.2 0.2 1", "0.2 0.3 0.9 1", "0.1 0.7 0.2 1", "0.9 0.6 0.1 1",
    "0.6 0.2 0.8 1", "0.2 0.8 0.8 1", "0.5 0.5 0.5 1", "0.8 0.4 0.6 1",
]


def fingertip_position(q: np.ndarray) -> np.ndarray:
    """Forward kinematics of the arm: joint angles -> fingertip xy."""
    return np.array(
        [LINK1 * np.cos(q[0]) + LINK2 * np.cos(q[0] + q[1]), LINK1 * np.sin(q[0]) + LINK2 * np.sin(q[0] + q[1])]
    )


def wrap_angle(a):
    """Angle(s) wrapped into [-pi, pi)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


def tip_bearing(q1: float) -> float:
    """The fingertip's angle from the upper arm's direction, seen from the base, at elbow angle ``q1``."""
    return float(np.arctan2(LINK2 * np.sin(q1), LINK1 + LINK2 * np.cos(q1)))


def inverse_kinematics(target: np.ndarray, q_now: np.ndarray, elbow: int = 0) -> np.ndarray:
    """Joint angles that put the fingertip on ``target``: of the two elbow solutions the nearer one
    (``elbow=0``), or the one with the elbow angle's sign ``elbow`` (+1 / -1)."""
    x, y = float(target[0]), float(target[1])
    r2 = x * x + y * y
    c = np.clip((r2 - LINK1**2 - LINK2**2) / (2 * LINK1 * LINK2), -1.0, 1.0)
    best, best_d = None, np.inf
    branches = (np.arccos(c), -np.arccos(c)) if elbow == 0 else (elbow * np.arccos(c),)
    for q1 in branches:
        q0 = np.arctan2(y, x) - tip_bearing(q1)
        q0 = q_now[0] + wrap_angle(q0 - q_now[0])  # joint0 is unlimited: the turn nearest the current angle
        d = abs(q0 - q_now[0]) + abs(q1 - q_now[1])
        if d < best_d:
            best, best_d = np.array([q0, q1]), d
    assert best is not None
    return best


class MultiTargetReacherEnv(MujocoEnv):
    """Reacher with ``num_targets`` targets (see module docstring)."""

    metadata = {"render_modes": ["rgb_array", "depth_array"], "render_fps": 50}  # noqa: RUF012

    def __init__(
        self,
        num_targets: int = 2,
        *,
        success_radius: float = 0.03,
        min_target_radius: float = 0.05,
        max_target_radius: float = 0.2,
        min_separation: float = 0.1,
        placement: str = "sectors",
        layout_seed: int = 0,
        expert_elbow: str = "nearest",
        styles: str = "direct",
        tuck_radius: float = 0.11,
        frame_skip: int = 2,
        render_mode: str | None = None,
        width: int = 240,
        height: int = 240,
    ):
        if num_targets < 1:
            raise ValueError(f"num_targets must be >= 1, got {num_targets}")
        if placement not in ("sectors", "uniform", "fixed"):
            raise ValueError(f"placement must be 'sectors', 'uniform' or 'fixed', got {placement!r}")
        if expert_elbow not in ("nearest", "random"):
            raise ValueError(f"expert_elbow must be 'nearest' or 'random', got {expert_elbow!r}")
        if styles not in ("direct", "direct+tucked"):
            raise ValueError(f"styles must be 'direct' or 'direct+tucked', got {styles!r}")
        self.expert_elbow = expert_elbow
        self.styles = styles
        self.tuck_radius = float(tuck_radius)
        self._min_radius = np.inf
        self.num_targets = int(num_targets)
        self.placement = placement
        self.success_radius = float(success_radius)
        self.min_target_radius = float(min_target_radius)
        self.max_target_radius = float(max_target_radius)
        self.min_separation = float(min_separation)
        self._layout: np.ndarray | None = None
        if placement == "fixed":
            self._layout = self._sample_targets(np.random.default_rng(layout_seed), "sectors")
        if styles == "direct":
            self.skill_names = tuple(f"target{j}" for j in range(self.num_targets))
        else:
            self.skill_names = tuple(f"target{j}/{m}" for j in range(self.num_targets) for m in ("direct", "tucked"))
        self._targets = np.zeros((self.num_targets, 2))
        obs_dim = 8 + 4 * self.num_targets
        obs_space = gym.spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float64)
        MujocoEnv.__init__(
            self,
            str(ASSET),
            frame_skip,
            observation_space=obs_space,
            render_mode=render_mode,
            width=width,
            height=height,
            default_camera_config={"trackbodyid": 0, "distance": 0.75, "elevation": -90.0},
        )
        self._target_sites = [
            mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, f"target{j}") for j in range(self.num_targets)
        ]
        self._fingertip = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "fingertip")

    def _initialize_simulation(self):
        sites = "\n".join(
            f'<site name="target{j}" pos="0 0 .01" size=".012" type="sphere" rgba="{_COLORS[j % len(_COLORS)]}"/>'
            for j in range(self.num_targets)
        )
        xml = ASSET.read_text().replace("<!-- TARGETS -->", sites)
        model = mujoco.MjModel.from_xml_string(xml)
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    # -- state -------------------------------------------------------------------------------------------
    @property
    def targets(self) -> np.ndarray:
        """Target positions, shape ``(N, 2)``."""
        return self._targets.copy()

    @property
    def fingertip(self) -> np.ndarray:
        return self.data.xpos[self._fingertip][:2].copy()

    def _sample_targets(self, rng: np.random.Generator, placement: str) -> np.ndarray:
        out = np.zeros((self.num_targets, 2))
        width = 2 * np.pi / self.num_targets
        margin = 0.1 * width if self.num_targets > 1 else 0.0
        for j in range(self.num_targets):
            for _ in range(1000):
                r = np.sqrt(rng.uniform(self.min_target_radius**2, self.max_target_radius**2))
                if placement == "sectors":
                    a = rng.uniform(j * width + margin, (j + 1) * width - margin)
                else:
                    a = rng.uniform(-np.pi, np.pi)
                p = np.array([r * np.cos(a), r * np.sin(a)])
                if self.styles != "direct" and abs(wrap_angle(a)) < 1.6:
                    continue  # both styles need room to differ: no target within 1.6 rad of the start arm
                if j == 0 or np.min(np.linalg.norm(out[:j] - p, axis=1)) >= self.min_separation:
                    break
            out[j] = p
        return out

    def reset_model(self):
        rng = self.np_random
        qpos = self.init_qpos + rng.uniform(-0.1, 0.1, size=self.model.nq)
        qvel = self.init_qvel + rng.uniform(-0.005, 0.005, size=self.model.nv)
        if self._layout is not None:
            self._targets = self._layout.copy()
        else:
            self._targets = self._sample_targets(rng, self.placement)
        for j, sid in enumerate(self._target_sites):
            self.model.site_pos[sid, :2] = self._targets[j]
        self.set_state(qpos, qvel)
        self._min_radius = float(np.linalg.norm(self.fingertip))
        return self._get_obs()

    def _get_obs(self) -> np.ndarray:
        q = self.data.qpos[:2]
        tip = self.fingertip
        return np.concatenate(
            [np.cos(q), np.sin(q), self.data.qvel[:2], tip, self._targets.ravel(), (tip - self._targets).ravel()]
        )

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        self.do_simulation(a, self.frame_skip)
        obs = self._get_obs()
        dist = np.linalg.norm(self.fingertip - self._targets, axis=1)
        rewards = -dist - 0.1 * float(np.sum(a**2))
        success = dist < self.success_radius
        if self.styles != "direct":
            self._min_radius = min(self._min_radius, float(np.linalg.norm(self.fingertip)))
            tucked = self._min_radius < self.tuck_radius
            rewards = np.repeat(rewards, 2)
            success = np.repeat(success, 2) & np.tile([not tucked, tucked], self.num_targets)
        info = {"skill_rewards": rewards, "skill_success": success, "effector": self.fingertip}
        if self.render_mode == "human":
            self.render()
        return obs, 0.0, False, False, info

    # -- experts -----------------------------------------------------------------------------------------
    def make_expert(
        self, skill: int, rng: np.random.Generator, noise: float = 0.03, kp: float | None = None,
        kd: float | None = None, fold: float = 2.6,
    ) -> Expert:
        """IK + joint-space PD towards target ``skill``; gains keep most torques inside [-1, 1].

        With the env's ``expert_elbow="random"`` each expert (one per demo) keeps one elbow solution, drawn
        from ``rng``. A ``tucked`` skill (``styles="direct+tucked"``) drives the elbow to ``fold`` rad while
        the fingertip is more than 0.6 rad (seen from the base) from the target, holding the shoulder until
        the elbow is folded and then turning it, and blends back to the IK solution below 0.6 rad (a
        function of the state: the expert stays Markov). Gains: 0.3 / 0.075 by default, 0.6 / 0.1 for both
        styles with ``styles="direct+tucked"`` (the tucked path is longer and must end inside the 50 steps)."""
        k = check_skill(skill, self.skill_names)
        if kp is None:
            kp = 0.3 if self.styles == "direct" else 0.6
        if kd is None:
            kd = 0.075 if self.styles == "direct" else 0.1
        j, tucked = (k, False) if self.styles == "direct" else (k // 2, bool(k % 2))
        elbow = int(rng.choice([-1, 1])) if self.expert_elbow == "random" else 0

        def expert(obs: np.ndarray) -> np.ndarray:
            q = np.arctan2(obs[2:4], obs[0:2])
            dq = obs[4:6]
            target = obs[8 + 2 * j : 10 + 2 * j]
            q_star = inverse_kinematics(target, q, elbow)
            if tucked:  # by the angle from the base between the fingertip and the target
                tip = obs[6:8]
                gap = wrap_angle(np.arctan2(target[1], target[0]) - np.arctan2(tip[1], tip[0]))
                w = float(np.clip((abs(gap) - 0.3) / 0.3, 0.0, 1.0))
                side = 1.0 if q_star[1] >= 0 else -1.0
                # with the forearm folded, the shoulder angle that points the fingertip at the target
                q0_fold = q_star[0] + tip_bearing(q_star[1]) - tip_bearing(side * fold)
                q0_ref = (1 - w) * q_star[0] + w * q0_fold
                if w == 1.0 and side * q[1] < fold - 0.5:
                    q0_ref = q[0]  # fold first, then turn
                q_star = np.array([q0_ref, (1 - w) * q_star[1] + w * side * fold])
            a = kp * (q_star - q) - kd * dq + noise * rng.standard_normal(2)
            return np.clip(a, -1.0, 1.0).astype(np.float32)

        return expert
