"""quadjax: adaptive nonlinear MPC (NMPC + L1) of a quadrotor landing on a moving UGV, in JAX."""

from .dynamics import INPUT_DIM, STATE_DIM, dynamics, hover_state, split_state
from .environment import Environment, apply_plant_effects, ground_effect, surface_height, ugv, ugv_position
from .integrate import rk4_step, rollout
from .params import QuadParams, crazyflie, hover_thrust, rotor_positions, torque_map
from .reference import estimate_velocity, extrapolate_reference, landing_target
from . import rotations

__all__ = [
    "INPUT_DIM", "STATE_DIM", "Environment", "QuadParams", "apply_plant_effects", "crazyflie",
    "dynamics", "estimate_velocity", "extrapolate_reference", "ground_effect", "hover_state",
    "hover_thrust", "landing_target", "rk4_step", "rollout", "rotations", "rotor_positions",
    "split_state", "surface_height", "torque_map", "ugv", "ugv_position",
]

from .mpc import RESULTS
from .ocp import CostWeights, OCPSolution, SolverConfig, hover_guess, ocp_cost, shift_guess, solve_ocp, state_error

__all__ += ["RESULTS", "CostWeights", "OCPSolution", "SolverConfig", "hover_guess", "ocp_cost",
            "shift_guess", "solve_ocp", "state_error"]

from .closed_loop import STATUS, Scenario, SimConfig, Trajectory, simulate, simulate_batch
from .l1 import L1Params, L1State, l1_control, l1_init, l1_input, l1_params, l1_predict
from .metrics import check_claims, run_metrics
from .nmpc import NMPCParams, NMPCState, blend_weights, nmpc_init, nmpc_params, nmpc_step
from .scenarios import SCENARIOS, scenario, scenarios

__all__ += ["STATUS", "Scenario", "SimConfig", "Trajectory", "simulate", "simulate_batch", "L1Params",
            "L1State", "l1_control", "l1_init", "l1_input", "l1_params", "l1_predict", "check_claims",
            "run_metrics", "NMPCParams", "NMPCState", "blend_weights", "nmpc_init", "nmpc_params",
            "nmpc_step", "SCENARIOS", "scenario", "scenarios"]
