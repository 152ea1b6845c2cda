"""Generic solvers for box-constrained optimal control problems (no quadrotor knowledge here)."""

from .boxqp import box_qp
from .ddp import RESULTS, DDPConfig, DDPSolution, DDPStats, rollout, solve_ddp

__all__ = ["RESULTS", "DDPConfig", "DDPSolution", "DDPStats", "box_qp", "rollout", "solve_ddp"]
