"""State and input inequality constraints of the NMPC, as values (``g(x, u, args) <= 0`` feasible).

A constraint is an ``equinox.Module`` whose numbers are array fields (leaves: vmap, sweep and
differentiate them) and whose ``__call__(x, u, args) -> g (p,)`` is written for one stage; the
solver (:func:`quadjax.mpc.solve_constrained`, an augmented Lagrangian around the box-DDP) keeps
every entry of ``g`` non-positive along the predicted trajectory. ``args`` is a
:class:`ConstraintArgs`: the vehicle's ``QuadParams`` and the stage's reference state.

Where they apply: a constraint with ``state_only = True`` (all the built-in ones) is imposed on the
predicted states ``x_1 .. x_N`` (the measured ``x_0`` is not a decision; a state constraint on it
could only be infeasible), one with ``state_only = False`` on ``(x_k, u_k)`` for ``k < N``. Write
your own by subclassing :class:`Constraint` (read the state's blocks with the layout's accessors,
:mod:`quadjax.dynamics`)::

    from quadjax.dynamics import position

    class Corridor(qj.constraints.Constraint):
        half_width: jax.Array
        def __call__(self, x, u, args):
            return jnp.abs(position(x)[1:2]) - self.half_width     # |y| <= half_width

A constraint may also read data that changes along the horizon (other vehicles' predicted
positions): the fields it names in ``horizon_fields`` have a leading axis over the horizon's
``N + 1`` nodes, and stage ``k`` (the terminal state: node ``N``) sees node ``k``'s slice.

Built-in: :func:`tilt_limit`, :func:`min_altitude`, :func:`max_altitude`, :func:`above_deck`,
:func:`speed_limit`; between vehicles (``quadjax.fleets``): :class:`Separation` and
:class:`DownwashCylinder`. Bad constraints (not a :class:`Constraint`, a value out of range, a ``g`` of
the wrong shape or not finite at the start, a floor above a ceiling) fail in :func:`check`, naming
the constraint: ``solve_ocp`` runs all of it before tracing (at its ``x0``); ``nmpc_params`` and
``scenario()`` check the types and the values (no state to evaluate ``g`` at), so a user
constraint whose ``g`` has the wrong shape is caught when a closed loop is traced.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .dynamics import LAYOUT
from .params import QuadParams
from .validation import concrete, fail, to_float

__all__ = [
    "Constraint",
    "ConstraintArgs",
    "TiltLimit",
    "MinAltitude",
    "MaxAltitude",
    "AboveDeck",
    "SpeedLimit",
    "Separation",
    "DownwashCylinder",
    "separation_rows",
    "downwash_rows",
    "tilt_limit",
    "min_altitude",
    "max_altitude",
    "above_deck",
    "speed_limit",
    "at_nodes",
    "check",
]


class ConstraintArgs(eqx.Module):
    """What a constraint may read besides ``(x, u)``: ``params`` (the NMPC's ``QuadParams``) and
    ``x_ref`` (n,), the stage's reference state (the predicted landing point for the deck
    constraints)."""

    params: QuadParams
    x_ref: jax.Array


class Constraint(eqx.Module):
    """Base class: ``__call__(x, u, args: ConstraintArgs) -> g`` (p,), feasible where ``g <= 0``.

    ``state_only`` (class attribute): ``g`` reads the state alone and is imposed on ``x_1 ..
    x_N``; set it ``False`` for a constraint on the input, imposed on ``(x_k, u_k)``, ``k < N``.
    ``horizon_fields`` (class attribute): names of fields with a leading axis of the horizon's
    ``N + 1`` nodes; stage ``k``'s call sees their node ``k`` (the others are the same at every
    stage)."""

    state_only: ClassVar[bool] = True
    horizon_fields: ClassVar[tuple[str, ...]] = ()

    def __call__(self, x, u, args: ConstraintArgs):
        raise NotImplementedError(f"{type(self).__name__} must define __call__(x, u, args) -> g")


def _safe_norm(v):
    """``|v|`` with a zero (not NaN) derivative at ``v = 0`` (the double-``where``)."""
    sq = jnp.sum(v * v)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


class TiltLimit(Constraint):
    """The body z axis within ``max_deg`` of the vertical: ``cos(max) - (1 - 2 (q_x^2 + q_y^2))
    <= 0`` (the world-z component of the body z axis of a unit quaternion, scalar first)."""

    max_deg: jax.Array

    def __call__(self, x, u, args):
        q = x[LAYOUT.quaternion]
        up = 1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2)
        return jnp.reshape(jnp.cos(jnp.deg2rad(self.max_deg)) - up, (1,))


class MinAltitude(Constraint):
    """An absolute floor: ``z_min - p_z <= 0`` (m, world frame)."""

    z: jax.Array

    def __call__(self, x, u, args):
        return jnp.reshape(self.z - x[LAYOUT.position][2], (1,))


class MaxAltitude(Constraint):
    """An absolute ceiling: ``p_z - z_max <= 0`` (m, world frame)."""

    z: jax.Array

    def __call__(self, x, u, args):
        return jnp.reshape(x[LAYOUT.position][2] - self.z, (1,))


class AboveDeck(Constraint):
    """Height above the moving deck, an approach corridor: ``margin + slope d - h <= 0``, with
    ``h = p_z - z_deck`` the height above the deck surface and ``d`` the horizontal distance to the
    landing point. The deck is read from the stage's reference (``z_deck = z_ref -
    reference_height``, the landing reference sits ``reference_height`` above the deck, and it moves
    with the UGV); ``slope = 0`` is a floor that moves with the deck, ``slope > 0`` a cone (a glide
    slope) whose apex is ``margin`` above the landing point."""

    margin: jax.Array
    slope: jax.Array
    reference_height: jax.Array

    def __call__(self, x, u, args):
        deck_z = args.x_ref[LAYOUT.position][2] - self.reference_height
        d = _safe_norm(x[LAYOUT.position][:2] - args.x_ref[LAYOUT.position][:2])
        return jnp.reshape(self.margin + self.slope * d - (x[LAYOUT.position][2] - deck_z), (1,))


class SpeedLimit(Constraint):
    """``|v| <= v_max``, written smooth as ``(|v|^2 - v_max^2) / (2 v_max) <= 0`` (m/s near the
    limit, differentiable everywhere)."""

    v_max: jax.Array

    def __call__(self, x, u, args):
        v = x[LAYOUT.velocity]
        return jnp.reshape((jnp.sum(v * v) - self.v_max**2) / (2.0 * self.v_max), (1,))


def separation_rows(d, distance):
    """``(d_min^2 - |d|^2) / (2 d_min)`` per row of the offsets ``d`` (..., 3) between two
    vehicles: the rows of :class:`Separation` (m near the limit, smooth everywhere)."""
    return (distance**2 - jnp.sum(d * d, axis=-1)) / (2.0 * distance)


def downwash_rows(d, radius, length):
    """``min((r^2 - rho^2) / (2 r), (L^2 - dz^2) / (2 L))`` per row of the offsets ``d`` (..., 3)
    between two vehicles: the rows of :class:`DownwashCylinder`."""
    side = (radius**2 - jnp.sum(d[..., 0:2] ** 2, axis=-1)) / (2.0 * radius)
    vertical = (length**2 - d[..., 2] ** 2) / (2.0 * length)
    return jnp.minimum(side, vertical)


class Separation(Constraint):
    """At least ``distance`` (m) from every active neighbour: ``(d^2 - |p - p_j|^2) / (2 d) <= 0``
    per neighbour ``j`` (m near the limit, smooth everywhere).

    ``others`` (N + 1, n, 3): the neighbours' predicted positions at each node of the horizon (a
    horizon field); ``active`` (n,): 1 where the row applies, 0 where it does not (the vehicle
    itself, a neighbour without a plan): an inactive row is ``-1``, never active."""

    distance: jax.Array
    others: jax.Array
    active: jax.Array
    horizon_fields: ClassVar[tuple[str, ...]] = ("others",)

    def __call__(self, x, u, args):
        g = separation_rows(x[None, LAYOUT.position] - self.others, self.distance)
        return jnp.where(self.active > 0, g, -1.0)


class DownwashCylinder(Constraint):
    """No vehicle inside the vertical cylinder (``radius``, half length ``length``, m) around
    another: per active neighbour ``j``, ``min((r^2 - rho^2) / (2 r), (L^2 - dz^2) / (2 L)) <= 0``
    with ``rho`` the horizontal and ``dz`` the vertical distance. Both branches are positive only
    when the vehicle is at most ``r`` from ``j``'s vertical axis and at most ``L`` above or below
    it: in ``j``'s downwash, or ``j`` in its own. ``others`` and ``active`` as for
    :class:`Separation`."""

    radius: jax.Array
    length: jax.Array
    others: jax.Array
    active: jax.Array
    horizon_fields: ClassVar[tuple[str, ...]] = ("others",)

    def __call__(self, x, u, args):
        g = downwash_rows(x[None, LAYOUT.position] - self.others, self.radius, self.length)
        return jnp.where(self.active > 0, g, -1.0)


def at_nodes(c: Constraint, nodes, batch: int | None = None) -> Constraint:
    """``c`` as one stage (or the stages ``nodes`` at once) sees it: its horizon fields indexed
    by ``nodes`` (an int or a slice); with ``batch`` the other leaves broadcast to a leading axis
    of that length (the stacked stages of the solver)."""
    if batch is None:
        out = c
    else:
        out = jax.tree.map(lambda a: jnp.broadcast_to(a, (batch, *jnp.shape(a))), c)
    names = type(c).horizon_fields
    if not names:
        return out
    return eqx.tree_at(
        lambda m: tuple(getattr(m, n) for n in names),
        out,
        tuple(jax.tree.map(lambda a: a[nodes], getattr(c, n)) for n in names),
    )


def _scalar(owner, field, value, rule, predicate):
    a = to_float(owner, field, value, ())
    c = concrete(a)
    if c is not None and not predicate(c):
        fail(owner, field, value, rule)
    return a


def tilt_limit(max_deg) -> TiltLimit:
    """The body z axis within ``max_deg`` degrees of the vertical, ``0 < max_deg <= 180``."""
    return TiltLimit(
        _scalar("tilt_limit()", "max_deg", max_deg, "0 < max_deg <= 180 (deg)",
                lambda c: 0 < c <= 180)
    )


def min_altitude(z) -> MinAltitude:
    """An absolute altitude floor ``p_z >= z`` (m)."""
    return MinAltitude(_scalar("min_altitude()", "z", z, "finite (m)", np.isfinite))


def max_altitude(z) -> MaxAltitude:
    """An absolute altitude ceiling ``p_z <= z`` (m)."""
    return MaxAltitude(_scalar("max_altitude()", "z", z, "finite (m)", np.isfinite))


def above_deck(margin, slope=0.0, reference_height=0.05) -> AboveDeck:
    """Height above the moving deck ``>= margin + slope * (horizontal distance to the landing
    point)``; ``reference_height`` (m) is how far above the deck the landing reference sits
    (``scenario()``'s ``landing_height``). ``margin <= reference_height`` (else the landing
    reference itself is infeasible), ``slope >= 0``."""
    own = "above_deck()"
    h = _scalar(own, "reference_height", reference_height, "reference_height >= 0 (m)",
                lambda c: c >= 0)
    m = _scalar(own, "margin", margin, "finite (m)", np.isfinite)
    mc, hc = concrete(m), concrete(h)
    if mc is not None and hc is not None and not mc <= hc:
        fail(own, "margin", margin, f"margin <= reference_height = {float(hc)} m (the landing "
             "reference would violate it)")
    s = _scalar(own, "slope", slope, "slope >= 0", lambda c: c >= 0)
    return AboveDeck(m, s, h)


def speed_limit(v_max) -> SpeedLimit:
    """``|v| <= v_max`` (m/s), ``v_max > 0``."""
    return SpeedLimit(_scalar("speed_limit()", "v_max", v_max, "v_max > 0 (m/s)", lambda c: c > 0))


@jax.jit
def _evaluate(c, x, u, args):
    return c(x, u, args)


def check(owner: str, constraints, x0=None, u0=None, params: QuadParams | None = None,
          x_ref=None) -> tuple:
    """``constraints`` as a tuple of :class:`Constraint` after the checks every entry point runs:
    each is a :class:`Constraint`, a floor is below every ceiling, and (given a state ``x0``, an
    input ``u0``, ``params`` and a reference ``x_ref``) each returns a 1-D ``g`` that is finite
    there. Raises ``TypeError`` / ``ValueError`` naming the constraint."""
    if constraints is None:
        return ()
    if isinstance(constraints, Constraint):
        constraints = (constraints,)
    if not isinstance(constraints, (tuple, list)):
        fail(owner, "constraints", constraints, "a tuple of quadjax.constraints.Constraint", TypeError)
    constraints = tuple(constraints)
    for i, c in enumerate(constraints):
        if not isinstance(c, Constraint):
            fail(owner, f"constraints[{i}]", c,
                 "a quadjax.constraints.Constraint (subclass it; a plain callable is not one)",
                 TypeError)
    floors = [concrete(c.z) for c in constraints if isinstance(c, MinAltitude)]
    ceilings = [concrete(c.z) for c in constraints if isinstance(c, MaxAltitude)]
    for f in floors:
        for c in ceilings:
            if f is not None and c is not None and np.any(f >= c):
                fail(owner, "constraints", f"min_altitude({float(np.max(f))})",
                     f"a floor below the ceiling max_altitude({float(np.min(c))}) (infeasible)")
    if x0 is not None:
        args = ConstraintArgs(params, x_ref)
        constraints_at_0 = tuple(at_nodes(c, 0) for c in constraints)
        leaves = jax.tree.leaves((constraints, params, x_ref, u0, x0))
        values = all(concrete(leaf) is not None for leaf in leaves)
        for i, c in enumerate(constraints_at_0):
            name = f"constraints[{i}] ({type(c).__name__})"
            try:  # compiled once per constraint class: a cheap check on every call after that
                g = _evaluate(c, x0, u0, args) if values else jax.eval_shape(c, x0, u0, args)
            except Exception as e:  # a user's __call__ that does not trace: say which one
                raise TypeError(f"{owner}: {name} failed on a state: {e}") from e
            if getattr(g, "ndim", None) != 1:
                fail(owner, name, getattr(g, "shape", g), "g of shape (p,): one value per row")
            if values and not np.all(np.isfinite(np.asarray(g))):
                fail(owner, name, np.asarray(g), "finite at the start state")
    return constraints
