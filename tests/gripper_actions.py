"""A fixed action sequence for the gripper-pusher's tests: the hand moves in all three axes, the gripper
opens and closes every 25 steps."""

from __future__ import annotations

import numpy as np


def scripted(n: int = 100) -> np.ndarray:
    k = np.arange(n)
    return np.stack([0.4 * np.cos(k / 6.0), 0.4 * np.sin(k / 5.0), 0.3 * np.cos(k / 8.0),
                     np.where((k // 25) % 2 == 0, -1.0, 1.0)], 1)
