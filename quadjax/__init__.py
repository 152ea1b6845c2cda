"""quadjax: adaptive nonlinear MPC (NMPC + L1) of a quadrotor landing on a moving UGV, in JAX."""


from . import constraints, rotations, touchdown

# the kernel modules fill in quadjax.model.KERNEL_PROVIDERS (the model layer imports neither)
from . import generated_model as generated_model  # noqa: I001
from . import native_model as native_model
from .closed_loop import STATUS, Scenario, SimConfig, Trajectory, simulate, simulate_batch
from .controller import Controller
from .cooperative import CooperativeModel, UGVModel, ugv_model
from .dynamics import INPUT_DIM, LAYOUT, STATE_DIM, StateLayout, dynamics, hover_state, split_state
from .environment import (
    Environment,
    apply_plant_effects,
    external_force,
    ground_effect,
    measured_state,
    surface_height,
    ugv,
    ugv_position,
    ugv_velocity_at,
)
from .fleets import (
    FleetController,
    FleetScenario,
    VehicleController,
    fleet,
    fleet_metrics,
    simulate_fleet,
    simulate_fleet_batch,
)
from .integrate import rk4_step, rollout
from .l1 import L1Params, L1State, l1_control, l1_init, l1_input, l1_params, l1_predict
from .metrics import check_claims, run_metrics
from .model import GroundEffectModel, ModelKernels, MotorLagModel, QuadrotorModel, check_model
from .mpc import RESULTS
from .nmpc import (
    NMPCParams,
    NMPCState,
    blend_weights,
    nmpc_commanded,
    nmpc_control,
    nmpc_init,
    nmpc_params,
    nmpc_step,
)
from .ocp import (
    CostWeights,
    OCPSolution,
    SolverConfig,
    hover_guess,
    ocp_cost,
    shift_guess,
    solve_ocp,
    state_error,
)
from .params import QuadParams, crazyflie, hover_thrust, rotor_positions, torque_map
from .predictions import PREDICTIONS, Prediction, PredictionRequest, register_prediction
from .reference import estimate_velocity, extrapolate_reference, landing_target
from .scenarios import FAULT_SCENARIOS, SCENARIOS, override_names, scenario, scenarios, stack
from .sweeps import SweepConfig, load_sweep, sweep
from .trajectories import load_trajectories, save_trajectories
from .tuning import TuneResult, load_weights, sensitivity, tune
from .version import __version__ as __version__

# ``quadjax.scenarios`` is the function (it shadows the module's name here): it carries the
# module's ``override_names`` and ``stack`` so that ``quadjax.scenarios.override_names()`` and
# ``quadjax.scenarios.stack(...)``, as the docstrings write them, work as well
scenarios.override_names = override_names
scenarios.stack = stack
del stack

__all__ = [
    "Controller",
    "FleetController",
    "FleetScenario",
    "VehicleController",
    "fleet",
    "fleet_metrics",
    "simulate_fleet",
    "simulate_fleet_batch",
    "INPUT_DIM",
    "RESULTS",
    "SCENARIOS",
    "FAULT_SCENARIOS",
    "STATE_DIM",
    "STATUS",
    "SweepConfig",
    "CostWeights",
    "Environment",
    "GroundEffectModel",
    "CooperativeModel",
    "UGVModel",
    "ugv_model",
    "L1Params",
    "L1State",
    "ModelKernels",
    "MotorLagModel",
    "NMPCParams",
    "NMPCState",
    "OCPSolution",
    "QuadParams",
    "QuadrotorModel",
    "Scenario",
    "SimConfig",
    "SolverConfig",
    "Trajectory",
    "TuneResult",
    "apply_plant_effects",
    "blend_weights",
    "check_claims",
    "check_model",
    "crazyflie",
    "dynamics",
    "estimate_velocity",
    "extrapolate_reference",
    "ground_effect",
    "hover_guess",
    "hover_state",
    "hover_thrust",
    "l1_control",
    "l1_init",
    "l1_input",
    "l1_params",
    "l1_predict",
    "load_sweep",
    "load_trajectories",
    "load_weights",
    "landing_target",
    "nmpc_commanded",
    "nmpc_control",
    "nmpc_init",
    "nmpc_params",
    "nmpc_step",
    "ocp_cost",
    "override_names",
    "LAYOUT",
    "StateLayout",
    "PREDICTIONS",
    "Prediction",
    "PredictionRequest",
    "register_prediction",
    "rk4_step",
    "rollout",
    "rotations",
    "constraints",
    "touchdown",
    "rotor_positions",
    "run_metrics",
    "save_trajectories",
    "scenario",
    "scenarios",
    "sensitivity",
    "shift_guess",
    "simulate",
    "simulate_batch",
    "solve_ocp",
    "split_state",
    "state_error",
    "surface_height",
    "sweep",
    "torque_map",
    "tune",
    "ugv",
    "ugv_position",
    "ugv_velocity_at",
    "external_force",
    "measured_state",
]
