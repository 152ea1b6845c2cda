"""Continuous-time quadrotor model (2.3.10) with rotor-thrust inputs (3.1.2-3.1.4) and linear drag (4.3.1).

The state's layout is a value, :class:`StateLayout`: the rigid body's named blocks ``[position (3),
quaternion (4), velocity (3), rates (3)]`` (:data:`LAYOUT`), then any extra blocks a model appends
(:meth:`StateLayout.extend`: the lagged thrusts of ``MotorLagModel``, the UGV of
``CooperativeModel``). A model owns its layout (``QuadrotorModel.layout``); code reads a block with
the layout's slices (``x[..., LAYOUT.quaternion]``) or the accessors (:func:`position`,
:func:`quaternion`, :func:`velocity`, :func:`rates`, :func:`rigid_body`), never with literal
indices. Every layout starts with the rigid body, so the accessors read any model's state.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from .params import QuadParams, torque_map
from .rotations import quat_multiply, quat_to_rotmat
from .validation import default_float

__all__ = [
    "StateLayout",
    "LAYOUT",
    "position",
    "quaternion",
    "velocity",
    "rates",
    "rigid_body",
    "motor_step",
    "STATE_DIM",
    "INPUT_DIM",
    "dynamics",
    "split_state",
    "check_state",
    "check_input",
    "hover_state",
]


@dataclasses.dataclass(frozen=True)
class StateLayout:
    """Named, contiguous blocks of a state vector, in order: ``blocks = ((name, size), ...)``.

    A static Python value (no arrays): the model's ``layout`` class attribute. ``layout.block(name)``
    (and the properties ``position``, ``quaternion``, ``velocity``, ``rates`` of the rigid body's
    blocks) is the block's ``slice``, to index with (``x[..., layout.velocity]``, or ``x[sl]``
    of a CasADi vector); :meth:`unpack` and :meth:`pack` go between a state (``(..., size)``) and a
    dict of its blocks. Slicing is exact, so code written with a layout computes what literal
    indices computed, to the bit.
    """

    blocks: tuple[tuple[str, int], ...] = (
        ("position", 3),
        ("quaternion", 4),
        ("velocity", 3),
        ("rates", 3),
    )

    def __post_init__(self):
        names = [name for name, _ in self.blocks]
        if len(set(names)) != len(names) or any(int(n) < 1 for _, n in self.blocks):
            raise ValueError(
                f"StateLayout.blocks = {self.blocks!r} violates the rule: distinct names, sizes >= 1"
            )

    @property
    def size(self) -> int:
        """The state dimension: the sum of the block sizes."""
        return sum(int(n) for _, n in self.blocks)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.blocks)

    def block(self, name: str) -> slice:
        """The ``slice`` of block ``name``; ``ValueError`` naming the known blocks otherwise."""
        start = 0
        for block, n in self.blocks:
            if block == name:
                return slice(start, start + int(n))
            start += int(n)
        raise ValueError(f"StateLayout: no block {name!r}; the blocks are {self.names}")

    def span(self, first: str, last: str) -> slice:
        """The ``slice`` from block ``first`` through block ``last`` (contiguous blocks in
        order): ``LAYOUT.span("velocity", "rates")`` is ``slice(7, 13)``, the twist."""
        lo, hi = self.block(first), self.block(last)
        if hi.start < lo.start:
            raise ValueError(f"StateLayout.span: block {last!r} comes before {first!r}")
        return slice(lo.start, hi.stop)

    @property
    def position(self) -> slice:
        """``p_w`` (3, m)."""
        return self.block("position")

    @property
    def quaternion(self) -> slice:
        """``quat_wb`` (4, unit, scalar first)."""
        return self.block("quaternion")

    @property
    def velocity(self) -> slice:
        """``v_w`` (3, m/s)."""
        return self.block("velocity")

    @property
    def rates(self) -> slice:
        """``omega_b`` (3, rad/s)."""
        return self.block("rates")

    def extend(self, *blocks: tuple[str, int]) -> StateLayout:
        """This layout with ``blocks`` ``(name, size)`` appended (a model with more states)."""
        return StateLayout((*self.blocks, *blocks))

    def unpack(self, x) -> dict:
        """``{name: x[..., block]}`` of a state ``x`` (..., size), in block order."""
        if jnp.shape(x)[-1:] != (self.size,):
            raise ValueError(
                f"StateLayout.unpack: x must have a last axis of {self.size} = {dict(self.blocks)}, "
                f"got shape {jnp.shape(x)}"
            )
        return {name: x[..., self.block(name)] for name in self.names}

    def pack(self, **blocks):
        """The state (..., size) of its blocks given by name (all of them, each (..., n)): the
        inverse of :meth:`unpack`."""
        if set(blocks) != set(self.names):
            raise ValueError(
                f"StateLayout.pack: give exactly the blocks {self.names}, got {tuple(blocks)}"
            )
        return jnp.concatenate([blocks[name] for name in self.names], axis=-1)


#: the rigid body's 13 states: the thesis' model and the first blocks of every model's layout
LAYOUT = StateLayout()

STATE_DIM = LAYOUT.size
INPUT_DIM = 4


def position(x):
    """``p_w`` (..., 3), m: the position block of a state (..., n) of any model's layout."""
    return x[..., LAYOUT.position]


def quaternion(x):
    """``quat_wb`` (..., 4), unit, scalar first: the attitude block of a state (..., n)."""
    return x[..., LAYOUT.quaternion]


def velocity(x):
    """``v_w`` (..., 3), m/s: the velocity block of a state (..., n)."""
    return x[..., LAYOUT.velocity]


def rates(x):
    """``omega_b`` (..., 3), rad/s: the body-rate block of a state (..., n)."""
    return x[..., LAYOUT.rates]


def rigid_body(x):
    """The rigid body's 13 states (..., 13) of a state (..., n) of any model's layout."""
    return x[..., :STATE_DIM]


def check_state(x, name="x"):
    """Raise ``ValueError`` at trace time unless ``x`` has shape (13,)."""
    if jnp.shape(x) != (STATE_DIM,):
        raise ValueError(
            f"{name} must have shape (13,) = [p(3), q(4) scalar first, v(3), omega(3)], got "
            f"{jnp.shape(x)}; batch with jax.vmap"
        )


def check_input(u, name="u"):
    """Raise ``ValueError`` at trace time unless ``u`` has shape (4,)."""
    if jnp.shape(u) != (INPUT_DIM,):
        raise ValueError(
            f"{name} must have shape (4,) = rotor thrusts [T0, T1, T2, T3] in N, got {jnp.shape(u)}; "
            "batch with jax.vmap"
        )


def split_state(x):
    """``x -> (p_w, quat_wb, v_w, omega_b)``."""
    return position(x), quaternion(x), velocity(x), rates(x)


def dynamics(x, u, params: QuadParams):
    """State derivative ``xdot = f(x, u)`` of the 13-state quadrotor (2.3.10), (3.1.2)-(3.1.4), (4.3.1).

    Args:
      x: (13,) state ``[p_w (m), quat_wb (unit, scalar first), v_w (m/s), omega_b (rad/s)]``.
      u: (4,) rotor thrusts ``T_i`` (N) as produced at the rotors (after saturation, ground effect and
        faults: this function applies no limits).
      params: ``QuadParams``.

    Returns:
      (13,) ``[v, 1/2 q o (0, omega), -g e3 + R(q) (0, 0, sum T)/m - C_d v / m,
      J^-1 (-omega x J omega + P T)]``.

    ``omega`` is the body-frame rate (the quaternion kinematics ``q o (0, omega)`` make it so).
    Drag reads Table 5.1's ``C_d`` in kg/s as a force ``-C_d v``, hence the ``1/m``.
    Differentiable in ``x``, ``u`` and every field of ``params``; vmap over any of them.
    """
    check_state(x)
    check_input(u)
    p, q, v, w = split_state(x)
    R = quat_to_rotmat(q)
    thrust = jnp.sum(u)
    acc = R[:, 2] * (thrust / params.mass) - params.drag / params.mass * v
    acc = acc.at[2].add(-params.gravity)
    qdot = 0.5 * quat_multiply(q, jnp.concatenate([jnp.zeros_like(w[:1]), w]))
    J = params.inertia
    tau = torque_map(params) @ u
    wdot = (tau - jnp.cross(w, J * w)) / J
    return jnp.concatenate([v, qdot, acc, wdot])


def hover_state(position=(0.0, 0.0, 0.0), dtype=None):
    """A level state at rest at ``position`` (m): ``[p, (1, 0, 0, 0), 0, 0]``; ``ValueError``
    unless ``position`` has 3 elements (vmap it for several)."""
    dtype = dtype or default_float()
    p = jnp.asarray(position, dtype=dtype)
    if p.shape != (3,):
        raise ValueError(f"hover_state: position has shape {p.shape}, not (3,): x, y, z in m")
    return jnp.concatenate([p, jnp.array([1.0, 0, 0, 0], dtype), jnp.zeros(6, dtype)])


def motor_step(thrust, u, plant: QuadParams, dt):
    """The rotors' first-order lag over one plant step: ``(thrust_next, thrust_mean)``.

    Each rotor's thrust ``T`` follows its command ``u`` (held over the step) as
    ``dT/dt = (u - T) / tau``, solved exactly: ``T(dt) = u + (T - u) exp(-dt / tau)``;
    ``thrust_mean`` is its mean over the step, ``u + (T - u) (tau / dt) (1 - exp(-dt / tau))``,
    the thrust the rigid body integrates with. The constant is per rotor and per step: spinning up
    (``u >= T``) ``tau = plant.motor_time_constant``, spinning down (``u < T``)
    ``tau = plant.motor_spin_down_ratio * plant.motor_time_constant``; the command is held, so the
    sign of ``u - T`` does not change within the step and this is the exact solution.
    ``tau = 0`` gives ``u`` for both, to the bit (instant thrust, the thesis' plant), with finite
    derivatives (the exponential is taken of a safe ``tau`` and selected away); ratio 1 is the
    symmetric lag to the bit. Differentiable in ``motor_time_constant`` and
    ``motor_spin_down_ratio``.
    """
    tau = plant.motor_time_constant
    # one scalar decay per constant, then selected per rotor: ratio 1 changes no bit
    up = _first_order(tau, dt)
    down = _first_order(plant.motor_spin_down_ratio * tau, dt)
    falling = u < thrust
    decay = jnp.where(falling, down[0], up[0])
    mean = jnp.where(falling, down[1], up[1])
    return u + (thrust - u) * decay, u + (thrust - u) * mean


def _first_order(tau, dt):
    """``(exp(-dt / tau), (tau / dt) (1 - exp(-dt / tau)))``, both 0 for ``tau = 0`` (safe
    derivatives: the exponential is taken of a safe ``tau`` and selected away)."""
    lagged = tau > 0
    safe = jnp.where(lagged, tau, 1.0)
    decay = jnp.where(lagged, jnp.exp(-dt / safe), 0.0)
    return decay, jnp.where(lagged, safe / dt * (1.0 - decay), 0.0)
