"""Generic solvers for box-constrained optimal control problems (no quadrotor knowledge here)."""

from . import native
from .boxqp import box_qp
from .ddp import RESULTS, DDPConfig, DDPSolution, DDPStats, riccati_sweep, rollout, solve_ddp

__all__ = [
    "RESULTS",
    "DDPConfig",
    "DDPSolution",
    "DDPStats",
    "box_qp",
    "native",
    "riccati_sweep",
    "rollout",
    "solve_ddp",
]
