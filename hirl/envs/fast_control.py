"""The gripper-pusher's fast control path, as a mixin over a robosuite single-arm env.

Fast control (``fast_control=True``): robosuite runs its whole OSC controller at each of the 25 physics
substeps of a control step (most of the step time). The fast path evaluates the OSC law's matrices
(Jacobian, operational-space inertia, nullspace) once per control step and re-evaluates only the PD
feedback (position/orientation error, joint velocities, gravity/Coriolis bias) at each substep from the
current state: the same control law with matrices held over 50 ms, written as one affine map of the raw
state. With ``direct_obs`` it also computes the OSC_POSITION goal itself (the stock controller's run is
skipped; a test checks the torque equals the stock one at the same state), runs its own substep loop on
the raw MuJoCo model/data and reads the grasp test from MuJoCo's contact list by geom id. The stock path
stays the default for ``robosuite.make``; ``benchmarks/gripper_pusher_speed.py`` prints both rates and
the end-effector deviation, and a test bounds it.

The host env sets ``fast_control`` and ``direct_obs`` (bools), ``_held`` (None at each reset) and the usual
robosuite attributes (``robots``, ``sim``, ``control_timestep``, ``model_timestep``, ``lite_physics``).
"""

from __future__ import annotations

from collections import OrderedDict
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from hirl.envs.held_osc import HeldOSC

_NO_SENSORS = int(mujoco.mjtDisableBit.mjDSBL_SENSOR)

if TYPE_CHECKING:  # a mixin: type-checked as the robosuite env it extends, an object at run time
    from robosuite.environments.manipulation.manipulation_env import ManipulationEnv as _Base
else:
    _Base = object


class FastControl(_Base):
    """The fast path's overrides of robosuite's ``_pre_action``, ``step`` and observation updates; each falls
    back to the stock method (``super()``) where the fast path is off."""

    fast_control: bool
    direct_obs: bool
    _held: HeldOSC | None

    def _held_osc(self) -> HeldOSC:
        if self._held is None:
            robot = self.robots[0]
            ids = np.asarray(robot._ref_actuators_indexes_dict[robot.arms[0]])
            self._held = HeldOSC(robot.part_controllers[robot.arms[0]], self.sim, ids)
        return self._held

    def _pre_action(self, action: np.ndarray, policy_step: bool = False) -> None:
        if not self.fast_control:
            super()._pre_action(action, policy_step)
        elif policy_step:
            if self.direct_obs:
                self._lean_control(action)
            else:
                super()._pre_action(action, policy_step)
                self._held_osc().capture()
        else:
            self._held_osc().apply()  # the gripper's command is constant over a control step: it stays in ctrl

    def _lean_control(self, action: np.ndarray) -> None:
        """robosuite's ``Robot.control`` for a policy step without the proprioception history it keeps for
        observables (eef force/acc buffers), which direct_obs skips: the stock controllers set their goals
        from ``action`` (and update J, M); the gripper's stock controller gives its command; the arm's
        torque is the held OSC law evaluated now, which is the stock OSC torque (the same terms at the same
        state; a test checks it), so the stock arm controller's own run is skipped."""
        robot = self.robots[0]
        cc = robot.composite_controller
        cc.update_state()
        arm = robot.arms[0]
        held = self._held_osc()
        if held.lean:
            for part, controller in cc.part_controllers.items():  # the other parts' goals, as cc.set_goal
                if part != arm:
                    lo, hi = cc._action_split_indexes[part]
                    a = action[lo:hi]
                    controller.set_goal(cc.grippers[part].format_action(a) if part in cc.grippers else a)
            lo, hi = cc._action_split_indexes[arm]
            held.capture_action(action[lo:hi])
        else:
            cc.set_goal(action)
            held.capture()
            held.c.new_update = True  # what the stock run_controller would have reset
        held.apply()
        ctrl = self.sim.data.ctrl
        rng = self.sim.model.actuator_ctrlrange
        for part in robot._enabled_parts:
            if part != arm and robot._enabled_parts[part] and part in cc.part_controllers:
                idx = robot._ref_actuators_indexes_dict[part]
                ctrl[idx] = np.clip(cc.part_controllers[part].run_controller(), rng[idx, 0], rng[idx, 1])

    def step(self, action: np.ndarray) -> tuple[OrderedDict, float, bool, dict]:
        """robosuite's step; on the fast path (fast_control, direct_obs, lite_physics, no viewer) the same
        substep loop -- mj_step1, control, mj_step2 -- on the raw MuJoCo model and data, without robosuite's
        per-substep wrappers and (skipped anyway) observable updates. MuJoCo's sensors (the wrist's
        force-torque pair, which only robosuite's observables read) are not evaluated there: they are outputs
        of the step, so the motion is the same bit for bit (tested), and ``sensordata`` keeps its last values."""
        if not (self.fast_control and self.direct_obs and self.lite_physics) or self.viewer is not None:
            return super().step(action)
        if self.done:
            raise ValueError("executing action in terminated episode")
        self.timestep += 1
        model, data = self.sim.model._model, self.sim.data._data
        step1, step2 = mujoco.mj_step1, mujoco.mj_step2
        flags = model.opt.disableflags
        model.opt.disableflags = flags | _NO_SENSORS  # only observables read the sensors (see the docstring)
        try:
            step1(model, data)
            self._lean_control(action)
            step2(model, data)
            apply = self._held_osc().apply
            for _ in range(int(self.control_timestep / self.model_timestep) - 1):  # as stock
                step1(model, data)
                apply()
                step2(model, data)
        finally:
            model.opt.disableflags = flags
        self.cur_time += self.control_timestep
        reward, done, info = self._post_action(action)
        return OrderedDict(), reward, done, info

    def _update_observables(self, force: bool = False) -> None:
        if self.direct_obs:  # nothing reads them: the host env's observation is read from the sim directly
            return
        super()._update_observables(force=force)

    def _get_observations(self, force_update: bool = False) -> OrderedDict:
        if self.direct_obs:
            return OrderedDict()
        return super()._get_observations(force_update=force_update)

