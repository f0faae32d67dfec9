"""The recorded run: every topic of a run as time-aligned numpy arrays.

One analysis path serves the in-process engine and the DDS run: the engine fills a
``RunArrays`` directly, the bag reader rebuilds the same object from a bag.
Index ``k`` is the control step, ``t[k] = k * control_period``; follower axis ``n``
follows ``robot_ids``. Missing samples (a DDS run that lost a message) are NaN.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: Columns of a full planar state: x [m], y [m], theta [rad], v [m/s], omega [rad/s].
STATE_COLUMNS = ('x', 'y', 'theta', 'v', 'omega')


@dataclass
class RunArrays:
    """All signals of one run, shape (K, ...) with K control steps."""

    t: np.ndarray                      # (K,) sim time of step k [s]
    robot_ids: list[int]               # follower ids, order of axis n
    leader: np.ndarray                 # (K, 5) leader state x, y, theta, v, omega
    truth: np.ndarray                  # (K, N, 5) true follower state at t_k (plant)
    pose: np.ndarray                   # (K, N, 3) measured pose x, y, theta (plant)
    leader_estimate: np.ndarray        # (K, N, 5) leader estimate as published by follower
    state_estimate: np.ndarray         # (K, N, 5) observer estimate x, y, theta, v, omega
    disturbance_estimate: np.ndarray   # (K, N, 2) observer delta1_hat, delta2_hat
    disturbance: np.ndarray            # (K, N, 2) true delta1, delta2 (plant)
    cmd: np.ndarray                    # (K, N, 2) kinematic command v_cmd, omega_cmd
    effort: np.ndarray                 # (K, N, 2) wheel torque left, right [N m]
    info_age: np.ndarray               # (K, N) information age of the leader estimate [s]
    scenario: dict[str, Any] = field(default_factory=dict)   # resolved (params.to_dict())
    wall_s: float = float('nan')       # wall time the run took, if known

    @property
    def steps(self) -> int:
        """Number of control steps K."""
        return int(self.t.shape[0])

    @property
    def followers(self) -> int:
        """Number of followers N."""
        return len(self.robot_ids)

    @staticmethod
    def empty(steps: int, robot_ids: list[int], scenario: dict[str, Any] | None = None,
              control_period: float = 0.01) -> RunArrays:
        """Allocate a run of ``steps`` steps filled with NaN (t filled in)."""
        n = len(robot_ids)

        def nan(*shape: int) -> np.ndarray:
            return np.full(shape, np.nan)

        return RunArrays(
            t=np.arange(steps) * control_period,
            robot_ids=list(robot_ids),
            leader=nan(steps, 5),
            truth=nan(steps, n, 5),
            pose=nan(steps, n, 3),
            leader_estimate=nan(steps, n, 5),
            state_estimate=nan(steps, n, 5),
            disturbance_estimate=nan(steps, n, 2),
            disturbance=nan(steps, n, 2),
            cmd=nan(steps, n, 2),
            effort=nan(steps, n, 2),
            info_age=nan(steps, n),
            scenario=dict(scenario or {}),
        )
