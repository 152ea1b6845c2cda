"""A world's cooperative UGV interface (plain Python: the real-time runner imports it without
JAX)."""

from __future__ import annotations

import numpy as np

__all__ = ["UGVDriving"]


class UGVDriving:
    """A world's cooperative UGV interface, over its
    :class:`quadjax.worlds.native.DrivenUGV` ``_driven`` (``None`` without a cooperative UGV):
    what the real-time plant loop calls. :class:`quadjax.worlds.native.PlantWorld` and the
    runner's MuJoCo plant have it."""

    _driven = None

    def command_ugv(self, speed: float, yaw_rate: float) -> None:
        """A cooperative UGV's velocity setpoint (a ``Twist`` on ``/ugv/cmd_vel``: ``linear.x``
        m/s and ``angular.z`` rad/s), held from the next period on until the next one."""
        if self._driven is None:
            raise ValueError(f"{type(self).__name__}.command_ugv: the scenario has no "
                             f"cooperative UGV (scenario(name, cooperative=True))")
        self._driven.command(speed, yaw_rate)

    def ugv_report(self, k: int) -> np.ndarray:
        """A cooperative UGV's report of step ``k`` (4,) ``[X, Y, psi, s]``: its state then with
        its sensor noise (what its ``/ugv/odom`` carries)."""
        return self._driven.report(k)

    @property
    def setpoint(self) -> np.ndarray:
        """A cooperative UGV's velocity setpoint in force ``[speed, yaw rate]``."""
        return self._driven.setpoint

    @property
    def ugv(self) -> list:
        """A cooperative UGV's plant states so far ((5,) each)."""
        return self._driven.ugv

    @property
    def ugv_commands(self) -> list:
        """A cooperative UGV's boxed ``[a, r]`` of each period driven."""
        return self._driven.ugv_commands
