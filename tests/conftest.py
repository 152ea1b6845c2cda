"""Test configuration: float64 and strict rank promotion everywhere (every test compares with an answer the code did not compute).

The ``jax.config`` updates run at import, before any test module imports ``quadjax``, so every
array the suite creates is float64 unless a test opts out with the ``float32`` fixture.

Compiled programs are kept in JAX's persistent compilation cache (``$QUADJAX_TEST_JAX_CACHE``,
default ``~/.cache/quadjax/jax-tests``; ``0`` turns it off): most of the suite's time is XLA
compiling, and a rerun on the same machine loads the executables instead. The cache is keyed by the
program, the flags and the jax version, so it never changes a result.
"""

import os

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")

_CACHE = os.environ.get(
    "QUADJAX_TEST_JAX_CACHE",
    os.path.join(os.path.expanduser("~"), ".cache", "quadjax", "jax-tests"),
)
_CACHE_CONFIG = {
    "jax_compilation_cache_dir": _CACHE,
    "jax_persistent_cache_min_compile_time_secs": 0.5,
    "jax_persistent_cache_min_entry_size_bytes": 0,
}
if _CACHE != "0":
    for _name, _value in _CACHE_CONFIG.items():
        jax.config.update(_name, _value)
        # the same cache for the processes tests start (CLI runs, notebook kernels, host devices)
        os.environ.setdefault(_name.upper(), str(_value))

import pathlib  # noqa: E402

import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

settings.register_profile(
    "quadjax",
    deadline=None,
    max_examples=30,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("quadjax")


@pytest.fixture
def float32():
    """Run a test with ``jax_enable_x64`` off (float32 defaults); restore the old value after."""
    previous = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", False)
    try:
        yield
    finally:
        jax.config.update("jax_enable_x64", previous)


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop JAX's in-memory caches after every test module. Each compiled XLA:CPU program holds
    memory mappings, and one process compiling the whole suite's programs would pass Linux's
    default ``vm.max_map_count`` (65530) and crash inside XLA; a later module reloads what it
    needs from the persistent compilation cache."""
    yield
    jax.clear_caches()


# -------------------------------------------------------------------------------------------------
# The fast tier: `python -m pytest -q -m "not slow and not gpu and not heavy"` (docs/development.md).
# A test is `heavy` when, from a cold compilation cache, it takes seconds on the 2-core CPU: it
# compiles a closed loop, a derivative through a solve, a batched or N = 100 solve, or starts a
# process that does. Listed here, by module and function name (all parametrisations), so that the
# tier is one table; a test that uses one of HEAVY_FIXTURES (a module-scoped compiled run) is heavy
# too. A listed name that no longer exists fails the collection.
HEAVY = {
    "test_cli.py": {
        "test_reproduce_into_a_tune_directory_is_refused_then_forced",
        "test_sweep_past_the_run_limit_is_refused_at_once",
        "test_a_second_writer_is_refused_and_changes_nothing",
    },
    "test_closed_loop.py": {
        "test_settling_time_on_synthetic_trajectory",
        "test_cli_reproduce_smoke",
        "test_every_chapter_5_run_equals_its_lane_in_the_batch",
        "test_l1_and_plant_substeps_agree_with_single_rate",
        "test_near_the_deck_ground_effect_offsets_the_nmpc_and_the_l1_removes_it",
        "test_contact_is_detected_not_integrated_through",
        "test_soft_touchdown_is_a_landing_and_rides_the_deck",
        "test_poisoned_lane_of_a_vmapped_solve",
    },
    "test_ocp_step.py": {
        "test_fused_float32_agrees_with_the_split_float32",
        "test_auto_resolves_to_the_fused_iteration_where_the_kernels_run",
    },
    "test_controller.py": {"test_delay_aware_controller_keeps_its_own_command_memory"},
    "test_constraints.py": {
        "test_closed_loop_holds_a_tilt_limit_the_thesis_nmpc_exceeds",
        "test_double_integrator_matches_slsqp",
        "test_envelope_theorem_and_gradient",
        "test_infeasible_lane_reported_and_isolated",
        "test_tilt_and_altitude_against_ipopt",
    },
    "test_mujoco_world.py": {"test_a_cooperative_ugvs_deck_in_mujoco_is_where_its_twists_drive_it"},
    "test_cooperative_split.py": {
        "test_feedback_is_the_prepared_affine_law_in_the_joint_box",
        "test_feedback_gain_is_the_joint_solves_derivative",
        "test_preparation_solves_from_the_predicted_joint_state",
    },
    "test_cooperative.py": {
        "test_cooperative_loop_deck_is_the_ugv_and_a_stuck_ugv_is_the_leader",
        "test_joint_model_with_a_standing_ugv_is_the_stock_model",
        "test_joint_ocp_matches_ipopt",
    },
    "test_ddp_generic.py": {
        "test_batch_branches_give_the_loop_answer_on_mixed_lanes",
        "test_box_active_lq_equals_condensed_qp",
        "test_nan_lane_in_vmapped_batch_is_isolated",
        "test_one_iteration_reports_max_steps_reached",
        "test_reverse_gradient_through_vmapped_solves_equals_per_lane_gradients",
    },
    "test_delay.py": {
        "test_assumed_delay_is_the_controllers_and_fractional",
        "test_offset_free_nmpc_removes_the_crosswind_offset",
        "test_prediction_over_the_delay_is_exact_for_a_perfect_model",
    },
    "test_dynamics_integrate.py": {"test_grad_plant_rollout_wrt_mass_and_rho"},
    "test_faults.py": {
        "test_rotor_loss_is_a_status_and_leaves_other_lanes_alone",
        "test_fault_scenarios_run",
        "test_gust_moves_the_vehicle_and_the_l1_pushes_back",
    },
    "test_lag.py": {
        "test_l1_tracking_the_lagged_thrust_estimates_nothing_on_a_perfect_lagging_plant",
        "test_lag_aware_nmpc_estimates_the_rotors_from_its_commands",
        "test_lag_aware_ocp_float32_smoke",
        "test_lag_aware_ocp_solves_to_the_ipopt_optimum",
        "test_lag_model_step_equals_the_oracle_and_the_analytic_lag",
    },
    "test_model.py": {
        "test_disagreeing_kernels_are_refused_with_a_warning",
        "test_height_dependent_model_solves_to_the_ipopt_optimum",
        "test_library_ground_effect_model_is_the_plants_ground_effect_over_the_deck",
        "test_model_is_a_value_of_the_closed_loop",
        "test_step_jacobian_uses_only_what_is_declared",
    },
    "test_native.py": {
        "test_bad_operands",
        "test_derivatives_are_the_reference_derivatives",
        "test_equals_reference",
        "test_solver_native_equals_jax",
        "test_structured_cost_terms_equal_the_generic_gauss_newton",
        "test_vmap_is_lanewise_and_float32",
    },
    "test_native_model.py": {
        "test_derivatives_are_the_reference_derivatives",
        "test_jacobians_equal_jacfwd_of_the_model",
        "test_rollout_equals_the_model_and_the_policy_reference",
        "test_solver_with_native_integrator_equals_jax",
        "test_threaded_batches_equal_the_reference",
        "test_vmap_over_params_lane_by_lane_and_float32",
    },
    "test_notebook.py": {"test_notebook_runs"},
    "test_ocp.py": {
        "test_hover_is_optimal_with_zero_cost",
        "test_a_short_budget_is_reported_as_such",
        "test_default_budget_reaches_ipopt_on_spinning_starts",
        "test_forward_mode_derivative_equals_finite_differences",
        "test_linearize_in_sweep_equals_ipopt",
        "test_position_free_jacobian_equals_jacfwd",
        "test_thesis_instances_equal_ipopt_n100",
        "test_thesis_instances_equal_ipopt_n30",
        "test_vmap_over_all_arguments_equals_loop",
    },
    "test_parallel.py": {"test_sharded_batch_equals_unsharded_on_two_host_devices"},
    "test_plant.py": {"test_lagging_rotors_reach_the_closed_loop"},
    "test_stability.py": {
        "test_the_real_closed_loop_follows_the_linearised_one",
        "test_an_l1_that_tracks_the_known_lag_leaves_the_nmpc_spectrum_alone",
    },
    "test_sweeps.py": {
        "test_steady_window_with_traced_ts",
        "test_grid_points_equal_single_runs",
        "test_ctrl_c_keeps_the_chunk_in_flight_and_exits_130",
        "test_a_plant_unlike_the_model_changes_the_flight",
    },
    "test_fleet.py": {
        "test_schedule_holds_then_descends_and_takeoff_ramps_to_the_station",
        "test_fleet_of_one_is_the_single_vehicle_loop_to_the_bit",
        "test_crossing_paths_keep_the_separation",
        "test_without_coordination_the_same_pair_collides",
        "test_a_failed_or_poisoned_vehicle_leaves_the_others_flying",
        "test_fleet_sweep_is_the_fleets_run_directly",
        "test_fleet_command_writes_its_run",
        "test_each_vehicle_starts_towards_its_own_reference",
    },
    "test_codegen.py": {
        "test_generated_jacobians_equal_jacfwd_of_the_jax_step",
        "test_generated_rollout_equals_the_jax_forward_pass",
        "test_vmap_over_parameters_and_model_fields_lane_by_lane",
        "test_float32_generated_kernels",
        "test_unlowerable_model_falls_back_with_the_reason",
        "test_disagreeing_generated_kernels_are_refused",
        "test_lag_aware_landing_equals_the_jax_path",
    },
    "test_tune.py": {"test_interrupted_and_damaged_tunings_resume_to_the_uninterrupted_weights"},
    "test_environment.py": {"test_turbulence_has_its_variance_and_first_order_correlation"},
    "test_metrics.py": {"test_settled_needs_the_whole_steady_window_inside_5_cm"},
    "test_trajectories.py": {
        "test_reproduce_writes_what_it_plotted_and_the_figures_redraw",
        "test_round_trip_is_bitwise",
    },
}
#: module-scoped fixtures that compile a closed loop, a sweep, a tuning run or an N = 30 solve
HEAVY_FIXTURES = {"swept_small", "batch_run", "controller_run", "noisy_runs", "delayed_runs", "swept", "tuned", "far_solution",
                  "crossing", "local", "client", "standing_deck_landing"}


def pytest_collection_modifyitems(config, items):
    checked = set()
    for item in items:
        module = pathlib.Path(str(item.fspath)).name
        name = getattr(item, "originalname", None) or item.name
        if name in HEAVY.get(module, ()) or HEAVY_FIXTURES & set(item.fixturenames):
            item.add_marker(pytest.mark.heavy)
        if module in HEAVY and module not in checked and getattr(item, "module", None):
            checked.add(module)
            missing = sorted(n for n in HEAVY[module] if not hasattr(item.module, n))
            if missing:
                raise pytest.UsageError(f"tests/conftest.py HEAVY names no test of {module}: {missing}")
