"""Closed-loop simulation: NMPC (+ L1) controlling the true plant over a landing run, one ``lax.scan``.

Per control step ``Ts``: the NMPC computes ``u_NMPC`` from the measured state (one warm-started real-
time iteration); then, ``l1_substeps`` times, the L1 computes ``u_L1`` (4.3.14-4.3.16), the command
``u_NMPC + u_L1`` is saturated to the thrust box (4.2.11) and to the plant's own rotor box, rotor
faults (5.5.1) and ground effect (3.1.9) act on it (section 5.2), the plant (``Scenario.plant``: its
own mass, inertia, drag, rho, ...) is integrated by RK4 over ``plant_substeps`` steps, and the L1
predictor is propagated with the saturated command (4.3.17).

Contact is detected, never integrated through: when the quadrotor reaches the surface below it, a
touchdown at most ``crash_speed`` is a landing (it then rides on the deck), a faster one is a crash
(frozen). A non-finite state or a tilt past 90 degrees is a divergence (frozen). A frozen lane never
poisons a vmapped batch.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .environment import Environment, apply_plant_effects, surface_height
from .integrate import rk4_step
from .l1 import L1Params, l1_control, l1_init, l1_predict
from .nmpc import NMPCParams, nmpc_init, nmpc_step
from .ocp import SolverConfig
from .parallel import batch_devices, shard_batch, vmap_chunked, vmap_sharded
from .params import QuadParams, _concrete
from .reference import landing_target

__all__ = ["Scenario", "SimConfig", "Trajectory", "STATUS", "simulate", "simulate_batch"]


class STATUS:
    """Per-sample flight status codes stored in ``Trajectory.status``."""

    flying = 0
    landed = 1
    crashed = 2
    diverged = 3
    names = ("flying", "landed", "crashed", "diverged")


class SimConfig(eqx.Module):
    """Static settings of a closed-loop run (shapes and loop counts only).

    steps: number of NMPC steps (duration = steps * ts). horizon: NMPC N. l1_substeps: L1 samples per
    NMPC step. plant_substeps: RK4 plant steps per L1 sample. rti_iters: SQP iterations per control step.
    init_iters: iterations of the converged solve before the first step. linearize: the solver's
    Jacobian layout (``SolverConfig.linearize``); ``"auto"`` takes ``"stages"``, except for batches
    of 16 scenarios or more when the native kernels are unavailable (``"sweep"`` is faster there
    with the all-JAX solver; with the kernels ``"stages"`` is 3.4x faster at B = 64).
    """

    steps: int = eqx.field(static=True, default=1000)
    horizon: int = eqx.field(static=True, default=100)
    l1_substeps: int = eqx.field(static=True, default=1)
    plant_substeps: int = eqx.field(static=True, default=1)
    rti_iters: int = eqx.field(static=True, default=1)
    init_iters: int = eqx.field(static=True, default=40)
    progress_every: int = eqx.field(static=True, default=0)
    linearize: str = eqx.field(static=True, default="auto")

    def __check_init__(self):
        if self.linearize not in ("auto", "stages", "sweep"):
            raise ValueError(
                f"SimConfig.linearize = {self.linearize!r} must be 'auto', 'stages' or 'sweep'"
            )
        if not isinstance(self.progress_every, int) or self.progress_every < 0:
            raise ValueError(
                f"SimConfig.progress_every = {self.progress_every!r} must be an int >= 0"
            )
        for name in (
            "steps",
            "horizon",
            "l1_substeps",
            "plant_substeps",
            "rti_iters",
            "init_iters",
        ):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"SimConfig.{name} = {v!r} violates the rule: integer >= 1")

    def solver(self) -> SolverConfig:
        linearize = "stages" if self.linearize == "auto" else self.linearize
        return SolverConfig(
            horizon=self.horizon, mode="rti", rti_iters=self.rti_iters, linearize=linearize
        )


class Scenario(eqx.Module):
    """Everything that defines one run, as arrays (so a list of scenarios stacks and vmaps).

    x0 (13,): initial state. model: the NMPC's / L1's internal ``QuadParams``. plant: the true
    vehicle's ``QuadParams`` (equal to ``model`` but for the mass in the thesis' scenarios; any field
    may differ). env: the plant world (UGV, ground effect, faults). nmpc: ``NMPCParams``. l1:
    ``L1Params`` (``gain = 0`` switches it off). ts: control sample time (s). landing_height: reference height above the deck
    (m). crash_speed: touchdown speed (m/s) above which a contact is a crash.
    """

    x0: jax.Array
    model: QuadParams
    plant: QuadParams
    env: Environment
    nmpc: NMPCParams
    l1: L1Params
    ts: jax.Array
    landing_height: jax.Array
    crash_speed: jax.Array

    def __check_init__(self):
        ts = _concrete(self.ts)
        if ts is not None and not np.all(ts > 0):
            raise ValueError(f"Scenario.ts = {ts.tolist()} violates the rule: ts > 0")
        cs = _concrete(self.crash_speed)
        if cs is not None and not np.all(cs > 0):
            raise ValueError(f"Scenario.crash_speed = {cs.tolist()} violates the rule: > 0")


class Trajectory(eqx.Module):
    """A closed-loop run. K = steps; arrays are per control step.

    t (K + 1,), x (K + 1, 13) states at the control instants, p_ref (K + 1, 3) target positions,
    u_nmpc (K, 4), u_l1 (K, 4) (last L1 sample of the step), u_applied (K, 4) saturated command,
    thrust (K, 4) thrust produced at the rotors (faults and ground effect), solver_result (K,) int
    (``RESULTS`` index of each RTI), status (K + 1,) ``STATUS`` codes, touchdown_speed (scalar m/s,
    NaN if no contact), event_time (scalar s of landing/crash/divergence, NaN if none).
    """

    t: jax.Array
    x: jax.Array
    p_ref: jax.Array
    u_nmpc: jax.Array
    u_l1: jax.Array
    u_applied: jax.Array
    thrust: jax.Array
    solver_result: jax.Array
    status: jax.Array
    touchdown_speed: jax.Array
    event_time: jax.Array


_PROGRESS_HOOKS = []


def _report_progress(k):
    for hook in _PROGRESS_HOOKS:
        hook(int(k))


def _simulate(sc: Scenario, config: SimConfig) -> Trajectory:
    dtype = sc.x0.dtype
    ts = sc.ts
    dt_l1 = ts / config.l1_substeps
    dt = dt_l1 / config.plant_substeps
    plant = sc.plant
    solver_cfg = config.solver()
    p_ref0 = landing_target(jnp.zeros((), dtype), sc.env, sc.landing_height)
    nm0 = nmpc_init(sc.x0, p_ref0, sc.nmpc, sc.model, ts, solver_cfg, config.init_iters)
    l10 = l1_init(sc.x0)
    nan = jnp.full((), jnp.nan, dtype)

    def l1_substep(carry, _):
        x, l1s, status, t, vtd, tev, u_mpc = carry
        l1s = l1_control(l1s, x, sc.model, sc.l1, dt_l1)
        u_l1 = sc.l1.gain * l1s.u_l1
        u_sat = jnp.clip(u_mpc + u_l1, sc.model.t_min, sc.model.t_max)
        u_rotor = jnp.clip(u_sat, plant.t_min, plant.t_max)  # what the real rotors can give

        def integrate(c, _):
            x, status, t, vtd, tev, thrust = c
            thrust = apply_plant_effects(u_rotor, x, t, plant, sc.env)
            xn = rk4_step(x, thrust, plant, dt)
            tn = t + dt
            height = xn[2] - surface_height(xn[:3], tn, sc.env)
            flying = status == STATUS.flying
            contact = flying & (height <= 0.0)
            speed = jnp.sqrt(jnp.sum((xn[7:10] - sc.env.ugv_velocity) ** 2))
            finite = jnp.all(jnp.isfinite(xn))
            tilted = finite & (1.0 - 2.0 * (xn[4] ** 2 + xn[5] ** 2) < 0.0)  # R33 < 0: past 90 deg
            diverged = flying & (~finite | tilted)
            crashed = contact & ~diverged & (speed > sc.crash_speed)
            landed = contact & ~diverged & ~crashed
            new_status = jnp.where(
                diverged,
                STATUS.diverged,
                jnp.where(crashed, STATUS.crashed, jnp.where(landed, STATUS.landed, status)),
            )
            # landed: ride on the deck (position follows the UGV, velocity equals its velocity)
            deck = jnp.concatenate(
                [
                    x[:2] + dt * sc.env.ugv_velocity[:2],
                    surface_height(x[:3], tn, sc.env)[None],
                    jnp.array([1.0, 0, 0, 0], dtype),
                    sc.env.ugv_velocity,
                    jnp.zeros(3, dtype),
                ]
            )
            # crashed: frozen where it hit the surface, at rest
            wreck = jnp.concatenate(
                [x[:2], surface_height(x[:3], tn, sc.env)[None], x[3:7], jnp.zeros(6, dtype)]
            )
            x_next = jnp.where(
                flying & ~contact & ~diverged,
                xn,
                jnp.where((status == STATUS.landed) | landed, deck, jnp.where(crashed, wreck, x)),
            )
            vtd = jnp.where(contact, speed, vtd)
            tev = jnp.where(new_status != status, tn, tev)
            return (x_next, new_status, tn, vtd, tev, thrust), None

        zero4 = jnp.zeros(4, dtype)
        (xn, status, t, vtd, tev, thrust), _ = jax.lax.scan(
            integrate, (x, status, t, vtd, tev, zero4), None, length=config.plant_substeps
        )
        l1s = l1_predict(l1s, x, u_sat, sc.model, sc.l1, dt_l1)
        # a frozen lane keeps finite numbers in its controller memory
        l1s = jax.tree.map(
            lambda a: jnp.where(status == STATUS.diverged, jnp.zeros_like(a), a), l1s
        )
        return (xn, l1s, status, t, vtd, tev, u_mpc), (u_l1, u_sat, thrust)

    def control_step(carry, k):
        x, nm, l1s, status, vtd, tev = carry
        if config.progress_every:
            jax.lax.cond(
                k % config.progress_every == 0,
                lambda: jax.debug.callback(_report_progress, k, ordered=False),
                lambda: None,
            )
        t = k * ts
        p_ref = landing_target(t, sc.env, sc.landing_height)
        x_meas = jnp.where(jnp.all(jnp.isfinite(x)), x, sc.x0)
        u_mpc, nm_next, sol = nmpc_step(nm, x_meas, p_ref, sc.nmpc, sc.model, ts, solver_cfg)
        ok = jnp.all(jnp.isfinite(u_mpc))
        u_mpc = jnp.where(ok, u_mpc, jnp.zeros_like(u_mpc))
        nm_next = jax.tree.map(lambda new, old: jnp.where(ok, new, old), nm_next, nm)
        (xn, l1s, status, _, vtd, tev, _), (u_l1s, u_sats, thrusts) = jax.lax.scan(
            l1_substep, (x, l1s, status, t, vtd, tev, u_mpc), None, length=config.l1_substeps
        )
        result = jnp.asarray(sol.result._value, jnp.int32)
        out = (xn, p_ref, u_mpc, u_l1s[-1], u_sats[-1], thrusts[-1], result, status)
        return (xn, nm_next, l1s, status, vtd, tev), out

    init = (sc.x0, nm0, l10, jnp.asarray(STATUS.flying, jnp.int32), nan, nan)
    ks = jnp.arange(config.steps)
    (xf, _, _, status_f, vtd, tev), outs = jax.lax.scan(control_step, init, ks)
    xs, p_refs, u_mpc, u_l1, u_app, thrust, res, status = outs
    t_grid = jnp.arange(config.steps + 1, dtype=dtype) * ts
    p_ref_last = landing_target(config.steps * ts, sc.env, sc.landing_height)
    return Trajectory(
        t=t_grid,
        x=jnp.concatenate([sc.x0[None], xs]),
        p_ref=jnp.concatenate([p_refs, p_ref_last[None]]),
        u_nmpc=u_mpc,
        u_l1=u_l1,
        u_applied=u_app,
        thrust=thrust,
        solver_result=res,
        status=jnp.concatenate([jnp.zeros((1,), jnp.int32), status]),
        touchdown_speed=vtd,
        event_time=tev,
    )


_simulate_jit = eqx.filter_jit(_simulate)


def _lane(config, outputs):
    if outputs is None:
        return lambda s: _simulate(s, config)
    return lambda s: outputs(_simulate(s, config), s)


@eqx.filter_jit
def _simulate_chunked(scenarios, config, chunk, outputs):  # chunk: a static int
    return vmap_chunked(_lane(config, outputs), chunk)(scenarios)


@eqx.filter_jit
def _simulate_sharded(scenarios, config, devices, chunk, outputs):  # devices: a static tuple
    return vmap_sharded(_lane(config, outputs), devices, chunk)(scenarios)


def simulate(scenario: Scenario, config: SimConfig = SimConfig()) -> Trajectory:
    """Run one closed-loop scenario (jitted). See the module docstring for the loop's structure.

    Differentiable with respect to every array in ``scenario`` (through the RTI iterations and the
    plant), vmappable over scenarios (``simulate_batch`` does it for a stacked batch).
    """
    return _simulate_jit(scenario, config)


def simulate_batch(
    scenarios: Scenario,
    config: SimConfig = SimConfig(),
    shard: bool = True,
    chunk: int | None = None,
    outputs=None,
):
    """Run a stacked batch of scenarios (leading axis on every array) in one compiled, vmapped call.

    With several local devices (GPUs, or host devices from ``XLA_FLAGS=
    --xla_force_host_platform_device_count=<cores>``) the batch is split over as many of them as
    divide it, each device running its block of lanes (``quadjax.parallel.vmap_sharded``);
    ``shard=False`` keeps it on one device. ``chunk``: lanes per block of
    ``quadjax.parallel.vmap_chunked`` on each device (smaller working set, same results); ``None``
    picks 32 above 64 lanes a device, ``0`` one vmap. ``outputs``: ``None`` returns the stacked
    ``Trajectory``; a function ``(Trajectory, Scenario) -> pytree`` of one lane (e.g. its metrics)
    is applied inside the compiled call, so only its result leaves the device (pass the same
    function object each time: it is part of the compile cache key).
    """
    batch = jax.tree.leaves(scenarios)[0].shape[0]
    if config.linearize == "auto":
        lin = "sweep" if batch >= _SWEEP_BATCH and not _native_kernels() else "stages"
        config = dataclasses.replace(config, linearize=lin)
    devices = batch_devices(batch) if shard else []
    if chunk is None:
        chunk = _CHUNK if batch // max(len(devices), 1) > _CHUNK_FROM else 0
    if len(devices) > 1:
        scenarios = shard_batch(scenarios, devices)
        return _simulate_sharded(scenarios, config, tuple(devices), chunk, outputs)
    return _simulate_chunked(scenarios, config, chunk, outputs)


def _native_kernels() -> bool:
    return SolverConfig().native_integrator()


#: lanes per block of simulate_batch(chunk=None), from this many lanes a device on
_CHUNK, _CHUNK_FROM = 32, 64
#: batch size from which ``SimConfig(linearize="auto")`` linearises inside the sweep (measured on
#: 2 CPU cores: per-instance RTI time is equal near B = 16, "sweep" is 1.26x faster at B = 256)
_SWEEP_BATCH = 16
