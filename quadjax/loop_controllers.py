"""The closed loop's controller variants as objects, chosen once from a scenario's structure.

A scenario's controller is one of two loops, each composed of two parts:

* the loop: :class:`LeaderFollower` (the thesis: the NMPC tracks a reference above the deck the
  UGV reports) or :class:`Cooperative` (the joint NMPC of the quadrotor and the UGV,
  :mod:`quadjax.cooperative`, which also commands the UGV);
* what the NMPC solves from, a :class:`Measured` state (the thesis) or the state predicted over
  the measurement's delay (:class:`DelayAware`), and which also decides what the L1's predictor
  steps with;
* what the NMPC predicts with, its :class:`Nominal` model (the thesis) or the model plus the
  L1's unmatched force as a known one (:class:`OffsetFree`,
  :class:`quadjax.model.DisturbedModel`).

The objects hold no arrays (every number is the scenario's, a traced argument), so they are
part of a program's structure: :func:`loop_controller` reads it from the scenario and the
config, the one place the variants are chosen. :func:`quadjax.simulate` and
:class:`quadjax.Controller` call the same methods; each takes the scenario ``sc``, the
:class:`quadjax.SimConfig` ``config``, the controller's memory (:class:`ControllerState`) and
the measurement ``y`` (13,):

* ``init``: the NMPC's memory at ``t = 0`` from a converged solve;
* ``step``: one control step's NMPC command (a whole real-time iteration);
* ``feedback`` and ``prepare``: the same step split as acados' ``rti_phase`` (the command from
  the law prepared at the previous step, then the next law);
* ``update``: the L1 predictor's step after the command went out, and the command memory.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .cooperative import (
    cooperative_control,
    cooperative_feedback,
    cooperative_init,
    cooperative_prepare,
    cooperative_prepare_at,
    relative_state,
)
from .dynamics import quaternion
from .l1 import L1State, l1_predict
from .model import DisturbedModel, QuadrotorModel
from .nmpc import (
    NMPCParams,
    NMPCState,
    nmpc_control,
    nmpc_control_feedback,
    nmpc_control_prepare,
    nmpc_init,
    nmpc_prepare_at,
)
from .params import hover_thrust
from .rotations import quat_to_rotmat

__all__ = [
    "DelayLine",
    "ControllerState",
    "Measured",
    "DelayAware",
    "Nominal",
    "OffsetFree",
    "LeaderFollower",
    "Cooperative",
    "loop_controller",
    "substep_times",
    "assumed_lag",
    "over_the_delay",
]


class DelayLine(eqx.Module):
    """The measurement path's memory, ring buffers of L1 samples (``config.max_delay`` control
    steps; one slot without a delay): ``measured`` (ring, 13), the measurements on their way (a
    slot not yet written holds ``x0``; the world's), and, of a delay-aware controller, its memory
    of the commands of the last samples, ``applied`` (ring, 4) the saturated ones its L1
    predictor steps with and ``commands`` (ring, 4) the NMPC's it predicts over the delay with
    (before the start: the hover thrust); ``None`` otherwise."""

    measured: jax.Array
    applied: jax.Array | None = None
    commands: jax.Array | None = None


class ControllerState(eqx.Module):
    """What the controller carries between periods: the NMPC's memory, the L1's state, the
    delay-aware controller's command memory (a :class:`DelayLine`; its measurement slots are
    the world's and unused by the controller), the control step's index ``k`` and, of a
    touchdown scenario, the mission's memory (:class:`quadjax.touchdown.MissionState`; ``None``
    otherwise)."""

    nmpc: object
    l1: object
    buf: object
    k: jax.Array
    mission: object = None


def substep_times(sc, config):
    """``(dt_l1, dt)``: the L1's sample time and the plant's step (s)."""
    dt_l1 = sc.ts / config.l1_substeps
    return dt_l1, dt_l1 / config.plant_substeps


def assumed_lag(sc, config):
    """The delay-aware controller's assumed delay in L1 samples: ``(a, m)``, ``a`` the fraction
    (snapped to the nearest integer within 1e-9: ``5 x 0.01 / 0.01`` is 5) and ``m = ceil(a)``,
    both clamped to the ring buffer (``config.max_delay`` control steps)."""
    ring = config.max_delay * config.l1_substeps
    dt_l1, _ = substep_times(sc, config)
    a = sc.assumed_delay / dt_l1
    near = jnp.round(a)
    a = jnp.clip(jnp.where(jnp.abs(a - near) <= 1e-9 * jnp.maximum(1.0, near), near, a), 0, ring)
    return a, jnp.ceil(a).astype(jnp.int32)


def over_the_delay(sc, config, y, buf: DelayLine, i):
    """The state at sample ``i`` predicted from the measurement ``y``, assumed to be of time
    ``i - a`` (:func:`assumed_lag`, fractional), by the controller's 13-state model under the NMPC
    commands of those samples (the delay-aware controller): a first step of ``(a - m + 1) dt``
    with the command of sample ``i - m``, then whole samples."""
    ring = config.max_delay * config.l1_substeps
    a, m = assumed_lag(sc, config)
    dt_l1, _ = substep_times(sc, config)
    mbuf = buf.commands
    model = QuadrotorModel()

    def body(x, j):
        h = jnp.where(j == 0, (a - m + 1) * dt_l1, dt_l1)
        xn = model.step(x, mbuf[(i - m + j) % ring], sc.model, h)
        return jnp.where(j < m, xn, x), None

    x_hat, _ = jax.lax.scan(body, y, jnp.arange(ring))
    return x_hat


class Measured(eqx.Module):
    """The thesis' controller: the NMPC solves from the measurement as it arrives, and the L1's
    predictor steps with the command just sent."""

    def memory(self, sc, config, buf: DelayLine) -> DelayLine:
        """The controller's slots of the delay line at the start (none)."""
        return buf

    def state(self, sc, config, y, buf: DelayLine, i):
        """The state the NMPC solves from at L1 sample ``i``: the measurement ``y``."""
        return y

    def update(self, sc, config, l1s: L1State, y, u_sat, u_mpc, buf: DelayLine, i):
        """The L1's predictor (:func:`quadjax.l1.l1_predict`) stepped with the sent command
        ``u_sat``. Returns ``(l1 state, buf)``."""
        dt_l1, _ = substep_times(sc, config)
        return l1_predict(l1s, y, u_sat, sc.model, sc.l1, dt_l1), buf


class DelayAware(Measured):
    """The delay-aware controller (``scenario(..., delay_aware=True)``): the measurement is
    taken as ``sc.assumed_delay`` old, the NMPC solves from it predicted over the delay
    (:func:`over_the_delay`) and the L1's predictor steps the measurement's time with the
    command of then; its commands' memory is the :class:`DelayLine`'s ``applied`` and
    ``commands``."""

    def memory(self, sc, config, buf: DelayLine) -> DelayLine:
        """Before the start the vehicle hovers at rest: the hover thrust in every slot."""
        ring = config.max_delay * config.l1_substeps
        hover = jnp.full((ring, 4), 1.0, sc.x0.dtype) * hover_thrust(sc.model)
        return DelayLine(buf.measured, hover, hover)

    def state(self, sc, config, y, buf: DelayLine, i):
        """The state at sample ``i`` predicted over the assumed delay (:func:`over_the_delay`)."""
        return over_the_delay(sc, config, y, buf, i)

    def update(self, sc, config, l1s: L1State, y, u_sat, u_mpc, buf: DelayLine, i):
        """The L1's predictor stepped with the command of the measurement's assumed time, and
        the sample's commands remembered."""
        dt_l1, _ = substep_times(sc, config)
        ring = config.max_delay * config.l1_substeps
        lag = jnp.round(assumed_lag(sc, config)[0]).astype(jnp.int32)
        u_then = jnp.where(lag == 0, u_sat, buf.applied[(i - lag) % ring])
        buf = DelayLine(buf.measured, buf.applied.at[i % ring].set(u_sat),
                        buf.commands.at[i % ring].set(u_mpc))
        return l1_predict(l1s, y, u_then, sc.model, sc.l1, dt_l1), buf


class Nominal(eqx.Module):
    """The thesis' prediction: the NMPC's model as the scenario gives it."""

    def init(self, sc, nm: NMPCState) -> NMPCState:
        return nm

    def observe(self, sc, nm: NMPCState, l1s: L1State, y) -> NMPCState:
        """The NMPC's memory after the measurement ``y`` and the L1's state (unchanged)."""
        return nm

    def params(self, sc, nm: NMPCState) -> NMPCParams:
        """The NMPC's parameters of the step."""
        return sc.nmpc


class OffsetFree(Nominal):
    """The offset-free NMPC (``scenario(..., offset_free=True)``): its prediction model
    (:class:`quadjax.model.DisturbedModel`) carries the L1's unmatched force ``R(q) [sigma_um,
    0]`` (world frame, N) through a first-order low-pass at the L1's cutoff, one update per
    control step, held in the NMPC's memory (``NMPCState.disturbance``, zero at the start)."""

    def init(self, sc, nm: NMPCState) -> NMPCState:
        return eqx.tree_at(lambda s: s.disturbance, nm, jnp.zeros(3, sc.x0.dtype),
                           is_leaf=lambda a: a is None)

    def observe(self, sc, nm: NMPCState, l1s: L1State, y) -> NMPCState:
        decay = jnp.exp(-sc.l1.cutoff * sc.ts)
        raw = quat_to_rotmat(quaternion(y)) @ jnp.concatenate([l1s.sigma_um,
                                                               jnp.zeros(1, y.dtype)])
        new = decay * nm.disturbance + (1.0 - decay) * raw
        force = jnp.where(jnp.all(jnp.isfinite(new)), new, nm.disturbance)
        return eqx.tree_at(lambda s: s.disturbance, nm, force)

    def params(self, sc, nm: NMPCState) -> NMPCParams:
        return eqx.tree_at(lambda p: p.prediction_model.force, sc.nmpc, nm.disturbance)


class LeaderFollower(eqx.Module):
    """The thesis' loop: the NMPC tracks a reference position (above the deck the UGV reports,
    or the touchdown mission's), solved from ``measurement``'s state with ``prediction``'s
    model."""

    measurement: Measured = Measured()
    prediction: Nominal = Nominal()

    def init(self, sc, config, p_ref0) -> NMPCState:
        """The NMPC's memory at the start, from a converged solve (``config.init_iters``
        iterations) at ``sc.x0`` towards ``p_ref0`` (3,); of a split iteration, the first
        feedback law too."""
        nm0 = nmpc_init(sc.x0, p_ref0, sc.nmpc, sc.model, sc.ts, config.solver, config.init_iters)
        if config.rti_split:  # the first feedback law: an iteration from the start
            nm0, _ = nmpc_prepare_at(nm0, sc.x0, p_ref0, sc.nmpc, sc.model, sc.ts, config.solver)
        return self.prediction.init(sc, nm0)

    def view(self, sc, config, cs: ControllerState, y):
        """``(x_now, NMPCState, NMPCParams)``: the state the NMPC solves from, its memory and
        its parameters after the measurement ``y``."""
        x_now = self.measurement.state(sc, config, y, cs.buf, cs.k * config.l1_substeps)
        nm = self.prediction.observe(sc, cs.nmpc, cs.l1, y)
        return x_now, nm, self.prediction.params(sc, nm)

    def step(self, sc, config, cs: ControllerState, y, p_ref):
        """The control step's command towards ``p_ref`` (3,): :func:`quadjax.nmpc.nmpc_control`
        from :meth:`view` (with ``config.rti_split``: :meth:`feedback`, then :meth:`prepare`).
        Returns ``(u_mpc (4,), NMPCState, result)``."""
        if config.rti_split:
            u, pending = self.feedback(sc, config, cs, y)
            nm_next, result = self.prepare(sc, config, cs.nmpc, pending, p_ref)
            return u, nm_next, result
        x_now, nm, nmpc = self.view(sc, config, cs, y)
        return nmpc_control(nm, x_now, p_ref, nmpc, sc.model, sc.ts, config.solver,
                            x_fallback=sc.x0)

    def feedback(self, sc, config, cs: ControllerState, y):
        """The feedback phase of a split step: the command from the law prepared at the previous
        step (:func:`quadjax.nmpc.nmpc_control_feedback`). Returns ``(u_mpc (4,), pending)``,
        ``pending`` what :meth:`prepare` needs besides the memory (``(x_meas, u, ok,
        disturbance)``, small: a robot's loop carries it between the two phases)."""
        x_now, nm, _ = self.view(sc, config, cs, y)
        u, ok, x_meas = nmpc_control_feedback(nm, x_now, sc.model, x_fallback=sc.x0)
        return u, (x_meas, u, ok, nm.disturbance)

    def prepare(self, sc, config, nm: NMPCState, pending, p_ref):
        """The preparation phase after the command went out: the next feedback law
        (:func:`quadjax.nmpc.nmpc_control_prepare`) from the memory ``nm`` towards ``p_ref``
        (3,) extrapolated one step. Returns ``(NMPCState, result)``."""
        x_meas, u, ok, disturbance = pending
        nm = eqx.tree_at(lambda s: s.disturbance, nm, disturbance, is_leaf=lambda a: a is None)
        return nmpc_control_prepare(nm, x_meas, u, ok, p_ref, self.prediction.params(sc, nm),
                                    sc.model, sc.ts, config.solver)

    def update(self, sc, config, l1s: L1State, y, u_sat, u_mpc, buf: DelayLine, i):
        """The L1 sample ``i``'s end: ``measurement``'s predictor step and command memory.
        Returns ``(l1 state, buf)``."""
        return self.measurement.update(sc, config, l1s, y, u_sat, u_mpc, buf, i)


class Cooperative(LeaderFollower):
    """The cooperative loop (``scenario(..., cooperative=True)``): one NMPC plans the quadrotor
    relative to the deck and the UGV's ``[a, r]`` from the UGV's reported state
    (:func:`quadjax.cooperative.cooperative_control`); its :meth:`step` and :meth:`feedback`
    take that state and the reference height above the deck instead of a reference position.
    Split (``config.rti_split``): the command from the joint law prepared at the previous step
    (:func:`quadjax.cooperative.cooperative_feedback`), then the next law from the joint state
    predicted one period on (:func:`quadjax.cooperative.cooperative_prepare`)."""

    def init(self, sc, config, p_ref0=None) -> NMPCState:
        """The joint NMPC's memory from a converged solve at ``sc.x0`` and ``sc.ugv0``; of a
        split iteration, the first feedback law too."""
        nm0 = cooperative_init(sc.x0, sc.ugv0, sc.env, sc.landing_height, sc.nmpc, sc.model,
                               sc.ts, config.solver, config.init_iters)
        if config.rti_split:  # the first feedback law: an iteration from the start
            x_rel0 = relative_state(sc.x0, sc.ugv0, sc.env.ugv_position0[2])
            nm0, _ = cooperative_prepare_at(nm0, x_rel0, jnp.zeros((), sc.x0.dtype), sc.env,
                                            sc.landing_height, sc.nmpc, sc.model, sc.ts,
                                            config.solver)
        return self.prediction.init(sc, nm0)

    def step(self, sc, config, cs: ControllerState, y, g, height):
        """The joint command from the measurement ``y`` and the UGV's reported state ``g`` (4,)
        ``[X, Y, psi, s]`` towards ``height`` above the deck. Returns ``(u_mpc (4,), w (2,) the
        UGV's command in its box, NMPCState, result)``."""
        if config.rti_split:
            u_mpc, w, pending = self.feedback(sc, config, cs, y, g, height)
            nm_next, result = self.prepare(sc, config, cs.nmpc, pending)
            return u_mpc, w, nm_next, result
        u_all, nm_next, result = cooperative_control(
            cs.nmpc, y, g, cs.k * sc.ts, sc.env, height, sc.nmpc, sc.model, sc.ts,
            config.solver, sc.x0)
        lo, hi = sc.nmpc.prediction_model.ugv.input_bounds()
        return u_all[:4], jnp.clip(u_all[4:6], lo, hi), nm_next, result

    def feedback(self, sc, config, cs: ControllerState, y, g, height):
        """The feedback phase of a split step: ``(u_mpc (4,), w (2,), pending)``, ``pending``
        what :meth:`prepare` needs besides the memory (the joint state, the command, whether it
        is finite, the time and the height)."""
        u, ok, x_rel = cooperative_feedback(cs.nmpc, y, g, sc.env, sc.nmpc, sc.model, sc.x0)
        return u[:4], u[4:6], (x_rel, u, ok, cs.k * sc.ts, height)

    def prepare(self, sc, config, nm: NMPCState, pending, p_ref=None):
        """The preparation phase after the command went out: the next joint law. Returns
        ``(NMPCState, result)``."""
        x_rel, u, ok, t, height = pending
        return cooperative_prepare(nm, x_rel, u, ok, t, sc.env, height, sc.nmpc, sc.model,
                                   sc.ts, config.solver)


def loop_controller(sc, config) -> LeaderFollower:
    """The controller object of scenario ``sc``'s structure under ``config``: the loop
    (cooperative with a UGV start ``sc.ugv0``), what it solves from (delay-aware with an
    ``sc.assumed_delay`` and a delay line, ``config.max_delay > 0``) and what it predicts with
    (offset-free with a :class:`quadjax.model.DisturbedModel`)."""
    ring = config.max_delay * config.l1_substeps
    measurement = DelayAware() if sc.assumed_delay is not None and ring > 0 else Measured()
    prediction = (OffsetFree() if isinstance(sc.nmpc.prediction_model, DisturbedModel)
                  else Nominal())
    loop = Cooperative if sc.ugv0 is not None else LeaderFollower
    return loop(measurement, prediction)
