"""The gripper-pusher's fast control path: robosuite's OSC control law with its matrices held for one
control step (Jacobian, operational-space inertia, nullspace evaluated once; the PD feedback and bias at
every physics substep), written as one affine map of the raw MuJoCo state. The same law as the stock
controller's; :mod:`hirl.envs.gripper_pusher` uses it with ``fast_control=True``."""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
from robosuite.controllers import load_composite_controller_config, load_part_controller_config
from robosuite.utils.control_utils import opspace_matrices


def osc_position_config(robot: str = "Panda") -> dict[str, Any]:
    """robosuite composite controller config: ``OSC_POSITION`` on the arm, the default gripper."""
    cfg = load_composite_controller_config(controller="BASIC", robot=robot)
    arm = load_part_controller_config(default_controller="OSC_POSITION")
    arm["gripper"] = {"type": "GRIP"}
    # only the arm this robot has: avoids robosuite's warnings about the BASIC template's other parts
    cfg["body_parts"] = {"right": arm}
    return cfg


class HeldOSC:
    """The OSC control law with its matrices held for one control step (see the module docstring).

    ``capture`` (after the stock controller's ``set_goal``) or ``capture_action`` (the same goal computed
    here) fixes the matrices at the first substep; ``torques`` then gives the torque for the current state
    at every substep:

        tau = A_p (x_d - x) + A_o e(R_d, R) + B qdot + C (q_0 - q) + bias(q, qdot)

    with A_p = J_p^T Lambda_p K_p, A_o = J_o^T Lambda_o K_o, B = -(J_p^T Lambda_p K_d,p J_p +
    J_o^T Lambda_o K_d,o J_o + k_v N^T M), C = k_p,null N^T M (stacked into one matrix) -- exactly the
    stock law's terms, with J, Lambda, N, M from the first substep.
    """

    def __init__(self, controller: Any, sim: Any, actuator_ids: np.ndarray):
        self.c = controller
        self.model = sim.model._model
        self.data = sim.data._data  # the raw mujoco.MjData: no robosuite binding overhead per substep
        self.site_id = sim.model.site_name2id(controller.ref_name)
        self.qpos_index = _as_slice(np.asarray(controller.qpos_index))
        self.qvel_index = _as_slice(np.asarray(controller.qvel_index))
        self.ctrl_index = _as_slice(np.asarray(actuator_ids))
        self.low = sim.model.actuator_ctrlrange[actuator_ids, 0].copy()
        self.high = sim.model.actuator_ctrlrange[actuator_ids, 1].copy()
        nv = self.model.nv
        self._jacp, self._jacr, self._full_m = np.zeros((3, nv)), np.zeros((3, nv)), np.zeros((nv, nv))
        c = controller
        # the configuration capture_action reproduces: robosuite's OSC_POSITION default
        self.lean = (c.input_type == "delta" and c.input_ref_frame == "base" and not c.use_ori
                     and c.impedance_mode == "fixed" and c.position_limits is None
                     and getattr(c, "_goal_update_mode", "achieved") == "achieved"
                     and c.interpolator_pos is None and c.interpolator_ori is None and c.uncoupling)
        self.ready = False
        # with slices for indices, views of the state the law reads and of the torques it writes, taken once (the
        # MjData's arrays stay where they are for the env's life; an env rebuilds its HeldOSC at each reset)
        views = all(isinstance(i, slice) for i in (self.qpos_index, self.qvel_index, self.ctrl_index))
        self._state = self._read_state() if views else None
        self._ctrl = self.data.ctrl[self.ctrl_index] if views else None
        self._z = np.empty(sum(p.size for p in self._read_state()[0]))
        self._tau = np.empty(len(self.low))

    def capture(self) -> None:
        """The law's matrices from the stock controller's state (after its ``set_goal``)."""
        c = self.c
        if c.interpolator_pos is not None or c.interpolator_ori is not None or not c.uncoupling:
            raise ValueError("fast_control supports the default OSC (no interpolator, uncoupled pos/ori)")
        self._build(c.mass_matrix, c.J_pos, c.J_ori, c.origin_pos + c.origin_ori @ c.goal_pos,
                    c.origin_ori @ c.goal_ori)

    def capture_action(self, arm_action: np.ndarray) -> None:
        """``set_goal(arm_action)`` + ``capture`` without the stock controller, for OSC_POSITION's default
        configuration (``self.lean``): a delta in the base frame from the achieved position, the achieved
        orientation held; J and M straight from MuJoCo (what the controller's ``update`` reads)."""
        c, m, d, sid = self.c, self.model, self.data, self.site_id
        delta = c.scale_action(arm_action)
        x_d = d.site_xpos[sid] + c.origin_ori @ delta[:3]
        r_d = d.site_xmat[sid].reshape(3, 3).copy()
        mujoco.mj_jacSite(m, d, self._jacp, self._jacr, sid)
        mujoco.mj_fullM(m, self._full_m, d.qM)
        qv = self.qvel_index
        if isinstance(qv, slice):
            self._build(self._full_m[qv, qv].copy(), self._jacp[:, qv].copy(), self._jacr[:, qv].copy(), x_d, r_d)
        else:
            self._build(self._full_m[np.ix_(qv, qv)], self._jacp[:, qv], self._jacr[:, qv], x_d, r_d)

    def _build(self, m: np.ndarray, jp: np.ndarray, jo: np.ndarray, x_d: np.ndarray, r_d: np.ndarray) -> None:
        c = self.c
        _, lam_p, lam_o, null = opspace_matrices(m, np.vstack([jp, jo]), jp, jo)
        kp, kd = np.asarray(c.kp, float), np.asarray(c.kd, float)
        jp_lam, jo_lam = jp.T @ lam_p, jo.T @ lam_o
        a_p = jp_lam * kp[:3]
        a_o = 0.5 * jo_lam * kp[3:]  # 0.5: the orientation error's factor, see below
        null_m = null.T @ m
        kp_null = 10.0
        kv_null = 2.0 * np.sqrt(kp_null)
        b = -(jp_lam @ (kd[:3, None] * jp) + jo_lam @ (kd[3:, None] * jo) + kv_null * null_m)
        q0 = np.asarray(c.initial_joint, float)
        # robosuite's orientation_error(R_d, R) = 0.5 sum_i r_i x rd_i = 0.5 vee(R_d R^T - R R_d^T), linear in
        # R: vee(.) = V vec(R) with vec row-major. So the whole law is affine in the raw state
        # z = [x, vec(R), qdot, q]:  tau = G z + c + bias(q, qdot), G and c fixed for the control step.
        v = np.zeros((3, 9))
        for row, (i, j) in enumerate(((2, 1), (0, 2), (1, 0))):  # S_ij - S_ji, S = R_d R^T
            v[row, 3 * j:3 * j + 3] += r_d[i]
            v[row, 3 * i:3 * i + 3] -= r_d[j]
        self.g = np.ascontiguousarray(np.hstack([-a_p, a_o @ v, b, -kp_null * null_m]))
        self.c0 = a_p @ x_d + kp_null * null_m @ q0
        self.ready = True

    def torques(self) -> np.ndarray:
        """The torque for the current state (a new array)."""
        return self._torques(np.empty(len(self.low)))

    def _read_state(self) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
        """The law's state [x, vec(R), qdot, q] and the bias (views where the indices are slices)."""
        d = self.data
        return ((d.site_xpos[self.site_id], d.site_xmat[self.site_id], d.qvel[self.qvel_index],
                 d.qpos[self.qpos_index]), d.qfrc_bias[self.qvel_index])

    def _torques(self, out: np.ndarray) -> np.ndarray:
        parts, bias = self._state or self._read_state()  # fancy indices copy: those are read afresh
        z, tau = self._z, self._tau
        np.concatenate(parts, out=z)
        np.dot(self.g, z, out=tau)
        tau += self.c0
        tau += bias
        np.maximum(tau, self.low, out=tau)
        return np.minimum(tau, self.high, out=out)

    def apply(self) -> None:
        """Write the torque for the current state into the arm's actuators."""
        if self._ctrl is not None:
            self._torques(self._ctrl)
        else:
            self.data.ctrl[self.ctrl_index] = self._torques(self._tau)


def _as_slice(idx: np.ndarray) -> slice | np.ndarray:
    """A contiguous index array as a slice (views, no copies), anything else unchanged."""
    if len(idx) and np.all(np.diff(idx) == 1):
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx
