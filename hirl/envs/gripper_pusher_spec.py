"""The gripper-pusher's layout, shared by the robosuite env (:mod:`hirl.envs.gripper_pusher`) and its
gymnasium face (:mod:`hirl.envs.gripper_pusher_gym`) without importing robosuite."""

from __future__ import annotations

OBS_KEYS = ("eef_pos", "eef_vel", "gripper_qpos", "block_pos", "block_minus_eef", "goal_xy", "goal_minus_block_xy")
"""The observation's parts, in order (3+3+2+3+3+2+2 = 18 floats); also robosuite observables of the env, so
a robomimic file of this env lists them under ``obs/``."""
ROBOSUITE_NAME = "GripperPusher"
"""The env's name in robosuite's registry (and in robomimic files of it)."""
TASK_KWARGS = ("block_range", "goal_range", "goal_min_distance", "goal_radius", "grasp_hold", "drift_steps",
               "carry_steps", "carry_height", "table_full_size", "table_friction")
START_MODES = ("table", "in_hand", "mixed")
"""Where an episode starts: the block on the table (the grasp's start), in the hand (the push's), or either."""

__all__ = ["OBS_KEYS", "ROBOSUITE_NAME", "START_MODES", "TASK_KWARGS"]
