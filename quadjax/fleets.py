"""A fleet on one deck: ``n`` quadrotors land on (or take off from) the ``n`` pads of one UGV.

The thesis' last open problem (chapter 6): several quadrotors coordinating their landing and
take-off on one UGV. Each vehicle is a whole :class:`quadjax.Scenario` (its own NMPC and L1, its
own plant and faults: one heavy, one with a weak rotor); the fleet stacks them on a leading
*vehicle* axis and runs them with ``jax.vmap`` (never a Python loop), and a batch of fleets is one
more ``vmap`` (:func:`simulate_fleet_batch`).

Coordination (docs/fleet.md):

* **Separation as constraints.** Every vehicle's NMPC keeps ``separation + separation_margin``
  from its neighbours' predicted positions (:class:`quadjax.constraints.Separation`) and stays out
  of their downwash cylinders (:class:`quadjax.constraints.DownwashCylinder`), met by the solver's
  augmented Lagrangian.
* **Distributed MPC, prioritised Jacobi.** All vehicles solve at once (one ``vmap``: linear in
  ``n``); each uses the plans its neighbours published at the previous instant, shifted one node
  (``NMPCState.plan``). ``scheme="priority"`` (the default): a vehicle yields to the vehicles before
  it in the landing order only (the first flies its own plan; no symmetric deadlock);
  ``scheme="jacobi"``: every vehicle yields to every other. A vehicle that is no longer flying (a
  wreck, a landed vehicle) is avoided by every vehicle, whatever the order.
* **A schedule.** Vehicle ``i`` in the landing order waits at ``hold_height`` above its pad until
  its slot ``i * slot_gap`` and then descends at ``transfer_speed`` (landing); on take-off it
  leaves its pad for its station at its slot, its reference moving at ``transfer_speed``.

Plant side: the thesis' ground effect over the deck for each vehicle, and a downwash model of
its own geometry (off by default, ``downwash_gain``; 1: the model as derived): the wake of a
vehicle above, by momentum theory and a round turbulent jet (:func:`wake_velocity`), pushes a
vehicle below by ``gain rho_air A u^2`` (world frame, held over the control step); the
constraint's cylinder (``downwash_radius``, ``downwash_length``) is the controllers' rule, not
the air's. Two vehicles closer than
``collision_distance`` have collided (``STATUS.collided``: both frozen where they met); a vehicle
that crashes, diverges or collides is a status of that vehicle, the others fly on and avoid it.

``fleet = 1`` is the single-vehicle closed loop (:func:`quadjax.simulate`) to the bit.
"""

from __future__ import annotations

import math
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .closed_loop import (
    Scenario,
    SimConfig,
    Trajectory,
    fit_contact,
    fit_delay,
    loop_init,
    loop_step,
    report_progress,
    trajectory,
)
from .constraints import DownwashCylinder, Separation
from .controller import (
    control_period,
    controller_state,
    feedback_period,
    prepare_period,
    zeros_of,
)
from .dynamics import LAYOUT, position
from .environment import ugv_position
from .loop_controllers import ControllerState
from .metrics import SETTLE_RADIUS_M, run_metrics
from .mpc import RESULTS
from .options import Option
from .plant import STATUS, status_codes
from .reference import landing_target
from .validation import check_finite, check_range, check_real_dtype, concrete, fail, is_traced

__all__ = [
    "FleetScenario",
    "wake_velocity",
    "FLEET_SETTINGS",
    "FLEET_DEFAULTS",
    "FLEET_UNITS",
    "FLEET_OUTCOMES",
    "MISSIONS",
    "SCHEMES",
    "fleet",
    "pad_layout",
    "vehicle_targets",
    "simulate_fleet",
    "simulate_fleet_batch",
    "fleet_metrics",
    "without_l1",
    "pair_distances",
    "neighbour_plans",
    "yield_to",
    "with_fleet_constraints",
    "vehicle_turns",
    "fleet_view",
    "mission_states",
    "final_references",
    "fleet_controller_init",
    "fleet_control_period",
    "fleet_feedback",
    "fleet_prepare",
    "FleetController",
    "VehicleController",
    "fleet_config",
    "vehicle_publish",
    "vehicle_control_period",
    "vehicle_feedback",
    "vehicle_prepare",
]

_GT0 = lambda a: a > 0  # noqa: E731
_GE0 = lambda a: a >= 0  # noqa: E731


def _setting(default, unit, doc, rule=None, ok=None, optional=False, kind="array", shape=()):
    return Option(kind=kind, default=default, doc=doc, unit=unit, text=rule, ok=ok,
                  optional=optional, low=0 if kind == "int" else None, shape=shape)


#: the fleet's settings (``fleet()`` overrides; the others go to every vehicle's ``scenario()``),
#: each declared once (:class:`quadjax.options.Option`: default, unit, rule, doc)
FLEET_SETTINGS = {
    "pads": _setting(None, "m (n, 2)", "each pad from the deck centre in the deck plane (None: "
                     "pad_layout(n, deck))", optional=True, shape=None),
    "stations": _setting(None, "m (n, 3)", "take-off targets from the deck centre's start, "
                         "world-fixed (None: above the pads' pattern)", optional=True, shape=None),
    "start_offsets": _setting(None, "m (n, 3)", "added to the scenario's start (None: the pads' "
                              "pattern)", optional=True, shape=None),
    "start_spacing": _setting(0.5, "m", "between neighbouring starts (landing) and stations "
                              "(take-off)", "start_spacing > 0 (m)", _GT0),
    "start_jitter": _setting(0.0, "m", "each vehicle's start moved by its own N(0, start_jitter) "
                             "in x and y", "start_jitter >= 0", _GE0),
    "jitter_seed": _setting(0, "", "the seed of those draws (a sweep sets it from its seed and "
                            "the sample)", kind="int"),
    "station_height": _setting(1.5, "m", "above the deck, of the default stations",
                               "station_height > 0 (m)", _GT0),
    "slot_gap": _setting(0.5, "s", "between consecutive vehicles' slots in the landing order",
                         "slot_gap >= 0", _GE0),
    "order": _setting(None, "", "the landing order, a permutation (None: 0, 1, ..., n - 1)",
                      optional=True, shape=None),
    "hold_height": _setting(0.5, "m", "above the deck, where a landing vehicle waits for its "
                            "slot", "hold_height > 0 (m)", _GT0),
    "transfer_speed": _setting(0.5, "m/s", "of the reference on its ramp (descent, or pad to "
                               "station)", "transfer_speed > 0 (m/s)", _GT0),
    "separation": _setting(0.2, "m", "the minimum distance between two vehicles",
                           "separation > 0 (m)", _GT0),
    "separation_margin": _setting(0.05, "m", "what the NMPCs add (their neighbours' plans are "
                                  "one step old)", "separation_margin >= 0 (m)", _GE0),
    "downwash_radius": _setting(0.15, "m", "the downwash cylinder's radius",
                                "downwash_radius > 0 (m)", _GT0),
    "downwash_length": _setting(1.0, "m", "how far below a vehicle its downwash reaches",
                                "downwash_length > 0 (m)", _GT0),
    "downwash_gain": _setting(0.0, "", "the downwash force on the plants (0: none; 1: the wake "
                              "model as derived)", "downwash_gain >= 0", _GE0),
    "collision_distance": _setting(0.1, "m", "centres closer than this have collided",
                                   "collision_distance > 0 (m)", _GT0),
}
#: each fleet setting's default (:data:`FLEET_SETTINGS`)
FLEET_DEFAULTS = {name: st.default for name, st in FLEET_SETTINGS.items()}
#: the unit of each fleet setting (:data:`FLEET_SETTINGS`)
FLEET_UNITS = {name: st.unit for name, st in FLEET_SETTINGS.items()}
#: ``mission``: land on the pads, or take off from them to the stations
MISSIONS = ("landing", "takeoff")
#: ``scheme``: whom a vehicle yields to
SCHEMES = ("priority", "jacobi", "none")
#: the fleet's outcome (``fleet_metrics()["fleet_outcome"]`` codes)
FLEET_OUTCOMES = ("success", "not_settled", "separation_violated", "vehicle_lost")
#: how far (m) an invalid (non-finite) plan is moved so that no constraint row sees it
_FAR = 1.0e3


class FleetScenario(eqx.Module):
    """A fleet: ``vehicles``, a :class:`quadjax.Scenario` stacked on a leading axis of ``n``
    vehicles, and the fleet's settings as arrays (``FLEET_DEFAULTS`` explains each): ``pads``
    (n, 2), ``stations`` (n, 3), ``slots`` (n,) s, ``rank`` (n,) each vehicle's place in the
    landing order, ``hold_height``, ``transfer_speed``, ``separation``, ``separation_margin``,
    ``downwash_radius``, ``downwash_length``, ``downwash_gain``, ``collision_distance``.
    ``mission`` (``MISSIONS``), ``scheme`` (``SCHEMES``) and ``contact`` (the vehicles' touchdown
    missions: land on their pads' surface, or take off from rest on them) are static. Stack fleets of one
    structure (same ``n``, mission and scheme) with ``quadjax.scenarios.stack`` for a batch."""

    vehicles: Scenario
    pads: jax.Array
    stations: jax.Array
    slots: jax.Array
    rank: jax.Array
    hold_height: jax.Array
    transfer_speed: jax.Array
    separation: jax.Array
    separation_margin: jax.Array
    downwash_radius: jax.Array
    downwash_length: jax.Array
    downwash_gain: jax.Array
    collision_distance: jax.Array
    mission: str = eqx.field(static=True, default="landing")
    scheme: str = eqx.field(static=True, default="priority")
    contact: bool = eqx.field(static=True, default=False)

    def __check_init__(self):
        if self.mission not in MISSIONS:
            fail("FleetScenario", "mission", self.mission, f"one of {MISSIONS}")
        if self.scheme not in SCHEMES:
            fail("FleetScenario", "scheme", self.scheme, f"one of {SCHEMES}")

    @property
    def size(self) -> int:
        """The number of vehicles ``n`` (the vehicle axis is the last batch axis of ``pads``)."""
        return self.pads.shape[-2]


def pad_layout(n: int, half_size=(0.5, 0.5)):
    """``n`` pads (n, 2) on a deck of ``half_size`` (m): a grid of ``cols = ceil(sqrt(n))``
    columns along the deck's length (x) and ``ceil(n / cols)`` rows, each pad at the centre of
    its cell (the last row centred when it is short)."""
    _check_n("pad_layout()", n)
    hx, hy = (float(v) for v in np.broadcast_to(np.asarray(half_size, float), (2,)))
    cols = math.ceil(math.sqrt(n))
    rows = math.ceil(n / cols)
    pads = []
    for r in range(rows):
        in_row = min(cols, n - r * cols)
        y = hy * (1.0 - (2 * r + 1) / rows) if rows > 1 else 0.0
        for c in range(in_row):
            x = hx * ((2 * c + 1 - in_row) / cols)
            pads.append((x, y))
    return np.asarray(pads)


def _check_n(owner, n):
    if isinstance(n, (bool, np.bool_)) or not isinstance(n, (int, np.integer)) or n < 1:
        fail(owner, "n", n, "an integer >= 1 (vehicles)")


def _check_array(owner, name, v, shape, what, scalar=False):
    """``v`` as a finite float array of ``shape`` (``scalar``: a number too, broadcast to it),
    ``ValueError`` naming ``name`` otherwise; a traced ``v`` is returned as a JAX array."""
    if is_traced(v):
        return jnp.asarray(v)
    rule = f"{'a number or ' if scalar else ''}an array of shape {shape} ({what})"
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):  # not numbers, or ragged
        fail(owner, name, v, rule)
    if a.shape != shape and not (scalar and a.shape == ()):
        fail(owner, name, a.tolist(), rule)
    if not np.all(np.isfinite(a)):
        fail(owner, name, a.tolist(), "finite")
    return np.broadcast_to(a, shape) if scalar else a


def fleet(name: str = "landing_l1_ge", n: int = 4, *, mission: str = "landing",
          scheme: str = "priority", contact: bool = False, vehicles=None,
          **overrides) -> FleetScenario:
    """A fleet of ``n`` vehicles, each ``quadjax.scenario(name, **overrides, **vehicles[i])``.

    ``name``: a landing scenario of ``SCENARIOS`` / ``FAULT_SCENARIOS`` (every vehicle's
    controller, plant and world; e.g. ``"landing_l1_ge"``: ground effect, NMPC + L1).
    ``mission``: ``"landing"`` (from the scenario's start, spread in the pads' pattern, onto
    the pads) or ``"takeoff"`` (from hovering ``landing_height`` above the pads, moving with the
    deck, to the stations). ``scheme``: ``"priority"``, ``"jacobi"`` or ``"none"`` (no separation
    constraints: the uncoordinated baseline); see the module docstring. ``contact``: ``False``
    (the thesis' hover above the pads) or ``True``: every vehicle flies the touchdown mission
    (``scenario(name, mission="touchdown")``, :mod:`quadjax.touchdown`) onto its pad, in contact
    with the deck, its descent starting when its slot's hold is over; a take-off starts at rest
    on the pads, rotors idle, each vehicle spinning up at its slot (``scenario(name,
    mission="takeoff")``, its approach point ``landing_height`` 0.2 m above its pad unless set).
    ``vehicles``: ``None``
    or a list of ``n`` dicts of per-vehicle ``scenario()`` overrides (one heavy:
    ``{"mass_factor": 2.0}``, one with a weak rotor: ``{"rotor4": 0.5}``). ``overrides``: the
    fleet's settings of ``FLEET_DEFAULTS`` and the ``scenario()`` overrides of every vehicle.

    Raises ``ValueError`` naming the field, before anything compiles: ``n < 1``, more vehicles
    than pads or pads of the wrong shape, a pad outside the deck (``platform_half_size``), two
    pads closer than the separation or the downwash radius, a separation (or another distance, a
    speed) ``<= 0``, a landing order that is not a permutation, a ``vehicles`` list of another
    length, an unknown scenario or override.

    Args:
      name: a landing scenario of ``SCENARIOS`` / ``FAULT_SCENARIOS``.
      n: number of vehicles, >= 1 (at most the deck's pads).
      mission: ``"landing"`` or ``"takeoff"``.
      scheme: ``"priority"``, ``"jacobi"`` or ``"none"``.
      contact: the vehicles' touchdown missions (land on, take off from the pads' surface).
      vehicles: ``None`` or ``n`` dicts of per-vehicle ``scenario()`` overrides.
      **overrides: the fleet's settings (``FLEET_DEFAULTS``) and every vehicle's ``scenario()``
        overrides.

    Returns:
      FleetScenario: the fleet (vehicles stacked on a leading axis of ``n``).

    Raises:
      ValueError: a bad count, pad, distance, order, ``vehicles`` list, scenario or override
        (naming the field).
    """
    from .scenarios import (
        DEFAULTS,
        FAULT_SCENARIOS,
        SCENARIOS,
        TOUCHDOWN_APPROACH_HEIGHT,
        scenario,
        stack,
    )

    owner = "fleet()"
    _check_n(owner, n)
    if mission not in MISSIONS:
        fail(owner, "mission", mission, f"one of {MISSIONS}")
    if scheme not in SCHEMES:
        fail(owner, "scheme", scheme, f"one of {SCHEMES}")
    if not isinstance(contact, (bool, np.bool_)):
        fail(owner, "contact", contact, "True or False")
    spec = SCENARIOS.get(name) or FAULT_SCENARIOS.get(name)
    if spec is None or spec[1].get("kind") == "hover":
        known = [k for k in (*SCENARIOS, *FAULT_SCENARIOS) if k != "hover"]
        raise ValueError(f"fleet(): unknown landing scenario {name!r}; known: {', '.join(known)}")
    settings = {k: overrides.pop(k) for k in list(overrides) if k in FLEET_DEFAULTS}
    cfg = {**FLEET_DEFAULTS, **settings}
    for k, st in FLEET_SETTINGS.items():  # the scalars, by their declarations
        if st.ok is None:
            continue
        check_real_dtype(owner, k, cfg[k])
        check_finite(owner, k, cfg[k])
        check_range(owner, k, cfg[k], st.rule, st.ok)
    seed = cfg["jitter_seed"]
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        fail(owner, "jitter_seed", seed, FLEET_SETTINGS["jitter_seed"].rule)
    half = _check_array(owner, "platform_half_size",
                        overrides.get("platform_half_size", DEFAULTS["platform_half_size"]), (2,),
                        "m, the deck's half sizes", scalar=True)
    if cfg["pads"] is None:
        pads = pad_layout(n, half)
    else:
        pads = np.asarray(cfg["pads"], float)
        if pads.ndim != 2 or pads.shape[1] != 2:
            fail(owner, "pads", pads.tolist(), "an array of shape (pads, 2) (m in the deck plane)")
        if pads.shape[0] < n:
            fail(owner, "pads", f"{pads.shape[0]} pads",
                 f"at least n = {n} pads (one per vehicle)")
        pads = pads[:n]
        if not np.all(np.isfinite(pads)):
            fail(owner, "pads", pads.tolist(), "finite")
    outside = np.any(np.abs(pads) > half + 1e-12, axis=1)
    if np.any(outside):
        fail(owner, "pads", pads[outside][0].tolist(),
             f"on the deck: |x| <= {half[0]}, |y| <= {half[1]} m (platform_half_size)")
    sep = max(float(concrete(cfg["separation"])), float(concrete(cfg["downwash_radius"])))
    if n > 1:
        d = np.linalg.norm(pads[:, None] - pads[None], axis=-1) + np.diag(np.full(n, np.inf))
        i, j = np.unravel_index(np.argmin(d), d.shape)
        if d[i, j] < sep:
            fail(owner, "pads", f"pads {i} and {j} {d[i, j]:.4g} m apart",
                 f"pads at least max(separation, downwash_radius) = {sep} m apart")
    order = np.arange(n) if cfg["order"] is None else np.asarray(cfg["order"])
    if order.shape != (n,) or sorted(order.tolist()) != list(range(n)):
        fail(owner, "order", np.asarray(cfg["order"]).tolist(),
             f"a permutation of 0 .. {n - 1} (the landing order)")
    rank = np.empty(n, int)
    rank[order] = np.arange(n)
    per = [{}] * n if vehicles is None else list(vehicles)
    if len(per) != n or not all(isinstance(v, dict) for v in per):
        fail(owner, "vehicles", f"{len(per)} entries", f"a list of n = {n} dicts of overrides")
    if any("mission" in v for v in per):
        fail(owner, "vehicles[i].mission", [v["mission"] for v in per if "mission" in v][0],
             "unset: the fleet's mission and contact choose every vehicle's")
    pitch = _pitch(pads)
    if cfg["start_offsets"] is None:
        starts = np.concatenate([pads / pitch * cfg["start_spacing"], np.zeros((n, 1))], 1)
        starts = starts if n > 1 else np.zeros((1, 3))
    else:
        starts = _check_array(owner, "start_offsets", cfg["start_offsets"], (n, 3), "m")
    jitter = float(concrete(cfg["start_jitter"]))
    if jitter > 0:
        draws = np.random.default_rng(int(seed)).normal(0.0, jitter, (n, 2))
        starts = starts + np.concatenate([draws, np.zeros((n, 1))], axis=1)
    base_offset = _check_array(owner, "start_offset", overrides.pop("start_offset", (0.0, 0.0, 0.0)),
                               (3,), "m", scalar=True)
    own_offsets = [_check_array(owner, f"vehicles[{i}].start_offset",
                                per[i].get("start_offset", (0.0, 0.0, 0.0)), (3,), "m", scalar=True)
                   for i in range(n)]
    if mission == "takeoff":  # every vehicle starts on its pad: a start setting would do nothing
        moved = [(k, v) for k, v, on in (
            ("start_offset", base_offset.tolist(), np.any(base_offset)),
            ("start_offsets", cfg["start_offsets"], cfg["start_offsets"] is not None),
            ("start_jitter", jitter, jitter > 0),
            ("vehicles[i].start_offset", [o.tolist() for o in own_offsets],
             any(map(np.any, own_offsets))),
        ) if on]
        if moved:
            fail(owner, moved[0][0], moved[0][1], "unset (0) for mission = 'takeoff': the "
                 "vehicles start on their pads")
    built = []
    for i in range(n):
        kw = {**overrides, **per[i]}
        if mission == "landing":  # the formation's offset, the vehicle's start and its own offset
            off = base_offset + starts[i] + own_offsets[i]
            kw["start_offset"] = tuple(off.tolist()) if np.any(off) else (0.0, 0.0, 0.0)
        if contact:  # the touchdown missions; a take-off at rest on the vehicle's own pad
            kw["mission"] = "touchdown" if mission == "landing" else "takeoff"
            if mission == "takeoff":
                kw["start_offset"] = (float(pads[i, 0]), float(pads[i, 1]), 0.0)
                kw.setdefault("landing_height", TOUCHDOWN_APPROACH_HEIGHT)
        try:
            built.append(scenario(name, **kw))
        except (ValueError, TypeError) as e:
            raise type(e)(f"fleet(): vehicle {i}: {e}") from None
    if built[0].ugv0 is not None:
        fail(owner, "cooperative", True, "False: a fleet's vehicles follow the UGV (its loop "
             "plans no UGV input)")
    # the schedule's targets are the deck's own: the UGV's late report is not modelled here
    for field, get in (("ugv_delay", lambda b: b.env.ugv_delay),
                       ("assumed_ugv_delay", lambda b: b.nmpc.reference_lead)):
        vals = [concrete(get(b)) for b in built]
        bad = [i for i, v in enumerate(vals) if v is not None and np.any(v != 0)]
        if bad:
            fail(owner, field if vehicles is None else f"vehicles[{bad[0]}].{field}",
                 float(vals[bad[0]]), "0 in a fleet (the UGV's late report is modelled in the "
                 "single vehicle's loop only)")
    vs = stack(built) if n > 1 else jax.tree.map(lambda a: a[None], built[0])
    if contact:  # the feet on the deck: each pad's vehicle (its own plant) inside the deck's edge
        arm = concrete(vs.plant.arm_length)
        if arm is not None:
            span = np.asarray(arm, float).reshape(n) / math.sqrt(2.0)
            over = np.any(np.abs(pads) > half[None, :] - span[:, None] + 1e-12, axis=1)
            if np.any(over):
                i = int(np.argmax(over))
                fail(owner, "pads", pads[i].tolist(),
                     f"|x| <= {half[0] - span[i]:.4g}, |y| <= {half[1] - span[i]:.4g} m with "
                     f"contact=True (platform_half_size less vehicle {i}'s feet's half span "
                     f"{span[i]:.4g} m: the vehicle stands on the deck)")
    dtype = vs.x0.dtype
    if cfg["stations"] is None:
        st = np.concatenate([pads / pitch * cfg["start_spacing"],
                             np.full((n, 1), float(cfg["station_height"]))], 1)
    else:
        st = _check_array(owner, "stations", cfg["stations"], (n, 3), "m")
    if mission == "takeoff" and not contact:  # hovering landing_height above the pads
        t0 = jnp.zeros((), dtype)
        p0 = jax.vmap(lambda e, h: landing_target(t0, e, h))(vs.env, vs.landing_height)
        pad3 = jnp.concatenate([jnp.asarray(pads, dtype), jnp.zeros((n, 1), dtype)], 1)
        x0 = vs.x0.at[:, LAYOUT.position].set(p0 + pad3).at[:, LAYOUT.velocity].set(vs.env.ugv_velocity)
        vs = eqx.tree_at(lambda s: s.x0, vs, x0)
    asarray = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    return FleetScenario(
        vehicles=vs,
        pads=asarray(pads),
        stations=asarray(st),
        slots=asarray(rank * cfg["slot_gap"]),
        rank=asarray(rank),
        hold_height=asarray(cfg["hold_height"]),
        transfer_speed=asarray(cfg["transfer_speed"]),
        separation=asarray(cfg["separation"]),
        separation_margin=asarray(cfg["separation_margin"]),
        downwash_radius=asarray(cfg["downwash_radius"]),
        downwash_length=asarray(cfg["downwash_length"]),
        downwash_gain=asarray(cfg["downwash_gain"]),
        collision_distance=asarray(cfg["collision_distance"]),
        mission=mission,
        scheme=scheme,
        contact=bool(contact),
    )


def _pitch(pads):
    """The smallest distance between two pads (1 for a single pad)."""
    n = pads.shape[0]
    if n < 2:
        return 1.0
    d = np.linalg.norm(pads[:, None] - pads[None], axis=-1) + np.diag(np.full(n, np.inf))
    return float(np.min(d))


def vehicle_targets(fl: FleetScenario, t):
    """Every vehicle's reference position (n, 3) at time ``t`` (s).

    Landing: its pad, ``landing_height`` above the moving deck; a vehicle with a later slot
    (``slots > 0``) waits ``hold_height`` above the deck and from its slot on descends at
    ``transfer_speed``. Take-off: until its slot the pad (``landing_height`` above it, moving
    with the deck), then a point moving at ``transfer_speed`` along the segment from the pad
    (where it was at the slot) to the station, which it stays at."""
    vs = fl.vehicles
    dtype = fl.pads.dtype
    deck = jax.vmap(lambda e, h: landing_target(t, e, h))(vs.env, vs.landing_height)
    pad3 = _pads3(fl)
    up = jnp.array([0.0, 0.0, 1.0], dtype)
    late = jnp.maximum(t - fl.slots, 0.0)
    if fl.mission == "landing":
        return deck + pad3 + _hold(fl, t)[:, None] * up[None, :]
    start = deck + pad3
    t0 = jnp.zeros((), dtype)
    origin = jax.vmap(lambda e: landing_target(t0, e, 0.0))(vs.env)
    goal = origin + fl.stations
    at_slot = jax.vmap(lambda e, h, s: landing_target(s, e, h))(vs.env, vs.landing_height,
                                                               fl.slots) + pad3
    length = jnp.sqrt(jnp.sum((goal - at_slot) ** 2, axis=1))
    frac = jnp.clip(fl.transfer_speed * late / jnp.maximum(length, 1e-9), 0.0, 1.0)
    path = at_slot + frac[:, None] * (goal - at_slot)
    return jnp.where((t >= fl.slots)[:, None], path, start)


def _pads3(fl: FleetScenario):
    """The pads (n, 3) as offsets from the deck's centre (in its plane)."""
    return jnp.concatenate([fl.pads, jnp.zeros((fl.size, 1), fl.pads.dtype)], axis=1)


def _hold(fl: FleetScenario, t):
    """How far (n,) m above its pad's ``landing_height`` a landing vehicle's reference waits at
    ``t``: ``hold_height - landing_height`` until its slot, then descending at
    ``transfer_speed`` to 0 (0 throughout for the first slot)."""
    vs = fl.vehicles
    late = jnp.maximum(t - fl.slots, 0.0)
    rise = fl.hold_height - vs.landing_height
    wait = jnp.clip(rise - fl.transfer_speed * late, 0.0, rise)
    return jnp.where(fl.slots > 0, wait, 0.0)


def vehicle_turns(fl: FleetScenario, t):
    """(n,) whether each vehicle's turn has come at ``t`` (a contact fleet's ``go``,
    :func:`quadjax.touchdown.mission_step`): a landing's hold is over (its reference at
    ``landing_height`` above its pad: the touchdown's descent may start), a take-off's slot is
    reached (it may spin up)."""
    if fl.mission == "landing":
        return _hold(fl, t) <= 0.0
    return t >= fl.slots


def mission_states(fl: FleetScenario, deck0):
    """The contact fleet's touchdown missions at the start (:func:`quadjax.touchdown.mission_init`,
    batched): each vehicle's deck its pad (``deck0`` (3,), the deck's reported centre, plus its
    pad's offset), a take-off of a later slot holding at rest."""
    from .touchdown import mission_init

    return jax.vmap(mission_init)(deck0[None, :] + _pads3(fl), fl.vehicles.touchdown,
                                  fl.slots > 0)


def fleet_view(fl: FleetScenario, status, phase):
    """``(flying, landed)`` (n,) of each vehicle as its neighbours treat it: the plant's status
    (``None`` where the controllers do not have it: a fleet flying in another engine) and, of a
    contact fleet, the vehicle's own mission: a vehicle whose rotors are at idle on its pad
    (phase ``down``) rests on the deck."""
    from .touchdown import PHASES

    if status is None:
        flying, landed = jnp.ones(fl.size, bool), jnp.zeros(fl.size, bool)
    else:
        flying, landed = status == STATUS.flying, status == STATUS.landed
    if fl.contact:
        resting = phase == PHASES.index("down")
        flying, landed = flying & ~resting, landed | resting
    return flying, landed


def pair_distances(positions):
    """Distances (..., n, n) between the vehicles' positions (..., n, 3), ``inf`` on the
    diagonal."""
    d = positions[..., :, None, :] - positions[..., None, :, :]
    n = positions.shape[-2]
    dist = jnp.sqrt(jnp.sum(d * d, axis=-1))
    return jnp.where(jnp.eye(n, dtype=bool), jnp.inf, dist)


def neighbour_plans(x, flying, landed, plans, ts, horizon: int):
    """``(plans (n, N + 1, 3), valid (n,))``: what each vehicle publishes, from the states ``x``
    (n, 13), whether each flies or has landed (n,) and the NMPCs' shifted plans. A flying vehicle
    its NMPC's plan; a landed one rides the deck (its velocity held); a wreck stays where it is; a
    non-finite plan is moved ``_FAR`` away and marked invalid."""
    j = jnp.arange(horizon + 1, dtype=x.dtype)[None, :, None]
    velocity = jnp.where(landed[:, None], x[:, LAYOUT.velocity], 0.0)
    held = x[:, None, LAYOUT.position] + j * ts[:, None, None] * velocity[:, None, :]
    plans = jnp.where(flying[:, None, None], plans, held)
    valid = jnp.all(jnp.isfinite(plans), axis=(1, 2))
    return jnp.where(valid[:, None, None], plans, _FAR), valid


def yield_to(fl: FleetScenario, valid, flying):
    """``active`` (n, n): row ``i`` marks the vehicles vehicle ``i`` keeps away from."""
    n = fl.size
    other = ~jnp.eye(n, dtype=bool)
    if fl.scheme == "jacobi":
        ahead = other
    else:  # priority: the vehicles before it in the landing order, and every non-flying one
        ahead = fl.rank[None, :] < fl.rank[:, None]
        ahead = ahead | ~flying[None, :]
    return (other & ahead & valid[None, :]).astype(fl.pads.dtype)


def with_fleet_constraints(fl: FleetScenario, plans, active):
    """The vehicles with :class:`Separation` and :class:`DownwashCylinder` appended to their
    NMPCs' constraints, reading the plans (``scheme="none"``: unchanged)."""
    vs = fl.vehicles
    if fl.scheme == "none" or fl.size == 1:
        return vs
    n = fl.size
    others = jnp.broadcast_to(jnp.swapaxes(plans, 0, 1), (n, *jnp.swapaxes(plans, 0, 1).shape))
    full = lambda a: jnp.broadcast_to(a, (n,))  # noqa: E731
    extra = (
        Separation(full(fl.separation + fl.separation_margin), others, active),
        DownwashCylinder(full(fl.downwash_radius + fl.separation_margin),
                         full(fl.downwash_length), others, active),
    )
    return eqx.tree_at(lambda s: s.nmpc.constraints, vs, vs.nmpc.constraints + extra)


#: kg/m^3: sea-level air (the wake's momentum and its push)
AIR_DENSITY = 1.225
#: the half-width's growth per metre of a round turbulent jet (Pope, Turbulent Flows, 2000:
#: 0.094-0.1): the wake's own geometry, not the constraint's
WAKE_SPREAD = 0.1


def _disc_area(plant):
    """The four rotor discs' area (m^2), of the shape of ``plant.mass``."""
    r = plant.rotor_radius
    r = r[..., None] if jnp.ndim(r) == jnp.ndim(plant.mass) else r  # one radius for four
    return jnp.sum(jnp.pi * jnp.broadcast_to(r, (*jnp.shape(r)[:-1], 4)) ** 2, axis=-1)


def wake_velocity(plant, rho2, dz):
    """The downward air speed (m/s) of a hovering vehicle's wake (``plant``: its
    ``QuadParams``) at horizontal distance ``sqrt(rho2)`` from its axis and ``dz > 0`` below it.

    Momentum theory gives the far wake ``u0 = 2 sqrt(T / (2 rho_air A))`` (``T = m g``, ``A`` the
    four rotor discs) carrying the momentum flux ``T``; below the vehicle the wake is a round
    turbulent jet with a Gaussian profile ``u = u_c exp(-ln 2 rho^2 / b^2)`` whose half-width
    grows as ``b = b0 + WAKE_SPREAD dz``, ``b0 = sqrt(A ln 2 / pi)`` (so that its flux
    ``rho_air u_c^2 pi b^2 / (2 ln 2)`` is ``T``) and ``u_c b = u0 b0`` (the flux kept at every
    depth). 0 above the vehicle. Differentiable in the positions."""
    area = _disc_area(plant)
    u0 = 2.0 * jnp.sqrt(plant.mass * plant.gravity / (2.0 * AIR_DENSITY * area))
    b0 = jnp.sqrt(area * jnp.log(2.0) / jnp.pi)
    below = dz > 0
    b = b0 + WAKE_SPREAD * jnp.where(below, dz, 0.0)
    u = u0 * b0 / b * jnp.exp(-jnp.log(2.0) * rho2 / b**2)
    return jnp.where(below, u, 0.0)


def _downwash(fl: FleetScenario, x, status):
    """The downwash force (n, 3) (N, world) on each vehicle from the flying vehicles above it:
    ``downwash_gain x rho_air A_i u^2`` summed over their wakes (:func:`wake_velocity`: the
    dynamic push of the wake's air on vehicle ``i``'s rotor discs ``A_i``)."""
    vs = fl.vehicles
    p = x[:, LAYOUT.position]
    d = p[None, :, :] - p[:, None, :]  # [i, j] = p_j - p_i
    rho2 = jnp.sum(d[..., 0:2] ** 2, axis=-1)
    dz = d[..., 2]
    source = jax.tree.map(lambda a: a[None] if jnp.ndim(a) else a, vs.plant)  # j along axis 1
    u = wake_velocity(source, rho2, dz)
    area = _disc_area(vs.plant)
    above = (dz > 0) & (status == STATUS.flying)[None, :] & ~jnp.eye(fl.size, dtype=bool)
    push = fl.downwash_gain * AIR_DENSITY * area * jnp.sum(jnp.where(above, u**2, 0.0), axis=1)
    push = jnp.where(jnp.isfinite(push), push, 0.0)
    return jnp.zeros_like(p).at[:, 2].set(-push)


def _collide(fl: FleetScenario, loops):
    """Vehicles (flying or landed) closer than ``collision_distance`` to another have collided:
    status ``collided``, frozen where they met."""
    v = loops.vehicle
    status = v.flight.status
    d = pair_distances(position(v.x))
    hit = jnp.any(d < fl.collision_distance, axis=1)
    moving = (status == STATUS.flying) | (status == STATUS.landed)
    hit = hit & moving
    new = jax.vmap(lambda h, st: STATUS.where(h, STATUS.collided, st))(hit, status)
    flight = eqx.tree_at(
        lambda f: (f.status, f.event_time), v.flight,
        (new, jnp.where(hit, v.flight.t, v.flight.event_time)),
    )
    return eqx.tree_at(lambda s: s.vehicle.flight, loops, flight)


def _only(tree):
    """The one vehicle of a fleet of one (the vehicle axis dropped)."""
    return jax.tree.map(lambda a: a[0], tree)


def _expand(tree):
    return jax.tree.map(lambda a: a[None], tree)


def _fleet_init(fl: FleetScenario, config: SimConfig):
    vs = fl.vehicles
    N = config.horizon
    if fl.size == 1:  # the single-vehicle loop itself (a vmap of one lane rounds otherwise)
        return _with_missions(fl, _expand(loop_init(_only(vs), config)))
    plans = jnp.broadcast_to(vs.x0[:, None, LAYOUT.position], (fl.size, N + 1, 3))
    flying = jnp.ones(fl.size, bool)
    active = yield_to(fl, jnp.ones(fl.size, bool), flying)
    # each vehicle's solver starts towards its own first reference (its pad or hold point), which
    # the first step's velocity estimate (4.2.13) then differences against: no jump at k = 0
    first = vehicle_targets(fl, jnp.zeros((), vs.x0.dtype))
    loops = jax.vmap(loop_init, in_axes=(0, None, 0))(with_fleet_constraints(fl, plans, active),
                                                     config, first)
    loops = eqx.tree_at(lambda s: s.nmpc.plan, loops, plans, is_leaf=lambda a: a is None)
    return _with_missions(fl, loops)


def _with_missions(fl: FleetScenario, loops):
    if not fl.contact:
        return loops
    deck0 = ugv_position(jnp.zeros((), fl.pads.dtype), _only(fl.vehicles.env))
    return eqx.tree_at(lambda s: s.mission, loops, mission_states(fl, deck0))


def _fleet_step(fl: FleetScenario, config: SimConfig, loops, k):
    vs = fl.vehicles
    t = k * vs.ts[0]
    targets = vehicle_targets(fl, t)
    contact = dict(pad=_pads3(fl), go=vehicle_turns(fl, t)) if fl.contact else {}
    if fl.size == 1:
        one = {key: v[0] for key, v in contact.items()}
        loops, outs = loop_step(_only(vs), config, _only(loops), k, targets[0], **one)
        return _expand(loops), _expand(outs)
    status = loops.vehicle.flight.status
    flying, landed = fleet_view(fl, status, None if loops.mission is None
                                else loops.mission.phase)
    plans, valid = neighbour_plans(loops.vehicle.x, flying, landed, loops.nmpc.plan, vs.ts,
                                   config.horizon)
    scs = with_fleet_constraints(fl, plans, yield_to(fl, valid, flying))
    push = _downwash(fl, loops.vehicle.x, loops.vehicle.flight.status)
    envs = eqx.tree_at(lambda e: e.wind_force, vs.env, vs.env.wind_force + push)
    step = lambda s, st, p, e, kw: loop_step(s, config, st, k, p, e, **kw)  # noqa: E731
    loops, outs = jax.vmap(step)(scs, loops, targets, envs, contact)
    loops = _collide(fl, loops)
    outs = eqx.tree_at(lambda o: o.status, outs, status_codes(loops.vehicle.flight.status))
    return loops, outs


def fleet_core(fl: FleetScenario, config: SimConfig, progress=None) -> Trajectory:
    """The fleet's closed loop as a traceable function (``config`` resolved): every vehicle's
    :class:`quadjax.Trajectory` stacked on the vehicle axis."""

    def body(loops, k):
        report_progress(progress, config, k)
        return _fleet_step(fl, config, loops, k)

    last, outs = jax.lax.scan(body, _fleet_init(fl, config), jnp.arange(config.steps))
    T = config.steps * fl.vehicles.ts[0]
    p_last = vehicle_targets(fl, T)
    if fl.contact:  # the missions' references at the end
        p_last = final_references(fl, last.mission, T, p_last)
    one = lambda s, o, st, p: trajectory(s, config, o, st, p)  # noqa: E731
    return jax.vmap(one, in_axes=(0, 1, 0, 0))(fl.vehicles, outs, last, p_last)


def final_references(fl: FleetScenario, missions, t, targets):
    """A contact fleet's references (n, 3) at ``t`` from its missions' states: each vehicle's
    :func:`quadjax.touchdown.mission_reference` on its pad, approaching its ``targets``."""
    from .touchdown import mission_reference

    vs = fl.vehicles
    deck = ugv_position(t, _only(vs.env))[None, :] + _pads3(fl)
    return jax.vmap(lambda ms, d, h, m, td, hv: mission_reference(ms, t, d, h, m, td, hv))(
        missions, deck, vs.landing_height, vs.model, vs.touchdown, targets)


_fleet_jit = eqx.filter_jit(fleet_core)


@eqx.filter_jit
def _fleet_batch_jit(fleets, config, outputs, progress):
    def lane(f):
        tr = fleet_core(f, config, progress)
        return tr if outputs is None else outputs(tr, f)

    return jax.vmap(lane)(fleets)


def _resolve(fl: FleetScenario, config: SimConfig, where: str, batched: bool) -> SimConfig:
    if not isinstance(fl, FleetScenario):
        raise TypeError(f"{where}: fl is a {type(fl).__name__}, not a FleetScenario "
                        "(quadjax.fleet(name, n, ...))")
    if not isinstance(config, SimConfig):
        raise TypeError(f"{where}: config is a {type(config).__name__}, not a SimConfig")
    if np.ndim(fl.pads) != (3 if batched else 2):
        raise ValueError(
            f"{where}: pads has shape {np.shape(fl.pads)}: "
            + ("stack the fleets first (quadjax.scenarios.stack); one fleet runs with "
               "simulate_fleet" if batched else
               "a stacked batch of fleets runs with simulate_fleet_batch")
        )
    vs = fl.vehicles
    config = config.resolve(vs.nmpc.prediction_model, vs.x0.dtype)
    ts = concrete(vs.ts)  # (n,) of a fleet, (B, n) of a batch
    if ts is not None and np.any(np.ptp(ts, axis=-1) != 0):
        fail(where, "ts", ts.tolist(), "one sample time for the whole fleet")
    return fit_contact(fit_delay(config, vs), vs)


def fleet_config(fl: FleetScenario, config: SimConfig, where: str = "fleet_config") -> SimConfig:
    """The ``config`` a fleet's loop runs with (resolved for the vehicles' model and dtype, its
    delay line and contact step fitted), as :func:`simulate_fleet` resolves it."""
    return _resolve(fl, config, where, False)


def simulate_fleet(fl: FleetScenario, config: SimConfig = SimConfig(), progress=None):
    """Run one fleet (jitted): every vehicle's :class:`quadjax.Trajectory` stacked on the vehicle
    axis (``tr.x`` (n, K + 1, 13), ...). ``config`` and ``progress`` as for
    :func:`quadjax.simulate` (one sample time for the whole fleet).

    Args:
      fl: the ``FleetScenario`` (``quadjax.fleet(...)``).
      config: the static ``SimConfig``, as for ``quadjax.simulate``.
      progress: ``None`` or a callback ``k -> None``.

    Returns:
      Trajectory: every vehicle's run, stacked on a leading vehicle axis.
    """
    return _fleet_jit(fl, _resolve(fl, config, "simulate_fleet()", False), progress)


def simulate_fleet_batch(fleets: FleetScenario, config: SimConfig = SimConfig(), outputs=None,
                         progress=None):
    """Run a stacked batch of fleets (a leading axis on every array: ``quadjax.scenarios.stack``) in
    one compiled, vmapped call. ``outputs``: ``None`` (the trajectories, (B, n, ...)) or a
    function ``(Trajectory of one fleet, FleetScenario) -> pytree`` applied inside the compiled
    call (e.g. :func:`fleet_metrics`). A lane's failure stays in its lane."""
    return _fleet_batch_jit(fleets, _resolve(fleets, config, "simulate_fleet_batch()", True),
                            outputs, progress)


def without_l1(fl: FleetScenario) -> FleetScenario:
    """``fl`` with every vehicle's L1 switched off (its gain 0: a value, so a batch of fleets
    with and without the L1 is one compiled program)."""
    return eqx.tree_at(lambda f: f.vehicles.l1.gain, fl, jnp.zeros_like(fl.vehicles.l1.gain))


def fleet_metrics(tr: Trajectory, fl: FleetScenario) -> dict:
    """Metrics of one fleet run (pure ``jax.numpy``; vmap it over a batch of fleets).

    Per vehicle (n,): every :func:`quadjax.run_metrics` entry, with ``target_error_m`` the final
    distance to its pad (landing, ``landing_height`` above it) or its station (take-off), and
    ``rows_unmet_steps`` the steps whose solve ended with its constraint rows not met
    (``RESULTS.constraints_violated`` or ``infeasible``: the separation bound's ``eps`` was not
    0 there, docs/fleet.md).
    Fleet: ``min_distance_m`` the least distance between two vehicles over the run;
    ``min_distance_time_s`` when; ``collisions`` the vehicles that collided; ``lost`` the
    vehicles that crashed, diverged or collided; ``all_settled_time_s`` the time from which
    every vehicle stays within 5 cm of its target (NaN: some never does; of a contact landing,
    the time from which every vehicle rests on the deck); of a contact landing,
    ``target_error_m`` is the horizontal distance to the pad's centre at the end and a vehicle is
    settled when its status is ``landed`` (at rest on the deck, :mod:`quadjax.touchdown`) within
    5 cm of it; ``fleet_outcome`` a
    ``FLEET_OUTCOMES`` code: ``vehicle_lost`` if any is lost, else ``separation_violated`` if two
    came closer than ``separation``, else ``not_settled`` if a vehicle is not within 5 cm of its
    target at the end (or not settled), else ``success``."""
    ts = fl.vehicles.ts[0]
    per = jax.vmap(lambda t: run_metrics(t, ts))(tr)
    d = pair_distances(jnp.swapaxes(position(tr.x), 0, 1))  # (K + 1, n, n)
    closest = jnp.min(d, axis=(1, 2))
    k_min = jnp.argmin(closest)
    status = tr.status[:, -1]
    lost_codes = [STATUS.names.index(s) for s in ("crashed", "diverged", "collided")]
    lost = jnp.isin(status, jnp.asarray(lost_codes))
    collided = status == STATUS.names.index("collided")
    error = per["final_position_error_m"]
    settled = per["settled"] & (error < SETTLE_RADIUS_M)
    if fl.contact and fl.mission == "landing":  # resting on the deck, on its pad
        error = jnp.sqrt(jnp.sum((tr.x[:, -1, 0:2] - tr.p_ref[:, -1, 0:2]) ** 2, axis=-1))
        settled = (status == STATUS.names.index("landed")) & (error < SETTLE_RADIUS_M)
    all_settled = jnp.all(settled)
    since = per["settling_time_s"]
    if fl.contact and fl.mission == "landing":  # since when it rests on the deck
        since = tr.touch.rest_since
    t_all = jnp.where(all_settled, jnp.max(since), jnp.nan)
    too_close = closest[k_min] < fl.separation
    outcome = jnp.where(
        jnp.any(lost), 3, jnp.where(too_close, 2, jnp.where(all_settled, 0, 1))
    ).astype(jnp.int32)
    # the steps whose solve ended with its inequality rows (separation, downwash) not met
    unmet = jnp.isin(tr.solver_result, jnp.asarray([RESULTS.constraints_violated._value,
                                                    RESULTS.infeasible._value]))
    return dict(
        per,
        target_error_m=error,
        rows_unmet_steps=jnp.sum(unmet, axis=-1).astype(jnp.int32),
        min_distance_m=closest[k_min],
        min_distance_time_s=tr.t[0, k_min],
        collisions=jnp.sum(collided).astype(jnp.int32),
        lost=jnp.sum(lost).astype(jnp.int32),
        all_settled_time_s=t_all,
        fleet_outcome=outcome,
    )


# ----------------------------------------------------------------------------------------------
# the fleet's controllers as an object (another engine steps the vehicles)


def fleet_controller_init(fl: FleetScenario, config: SimConfig) -> ControllerState:
    """Every vehicle's controller memory at ``t = 0`` (batched on the vehicle axis): the loop's
    (:func:`simulate_fleet`'s start) less the plants."""
    return controller_state(_fleet_init(fl, config))


def fleet_control_period(fl: FleetScenario, config: SimConfig, cs: ControllerState, y, deck):
    """One control period of the fleet's controllers from their memory ``cs``, the measurements
    ``y`` (n, 13) and the deck's reported position ``deck`` (3,): each vehicle's NMPC keeps its
    separation from the plans its neighbours published last period (a vehicle whose
    measurement is not finite, or that rests on its pad, publishes where it is, moving with the
    deck), its reference its schedule's point (:func:`vehicle_targets`), a contact fleet's
    mission on its own pad. Returns ``(u_sat (n, 4), u_mpc, u_l1, result, phase, p_ref (n, 3),
    next memory)``; the controllers read nothing but ``y`` and ``deck`` (no plant status)."""
    vs = fl.vehicles
    t = cs.k[0] * vs.ts[0]

    def one(sc, c, yi, pad, hover, go):
        return control_period(sc, config, c, yi, pad, hover, go)

    return jax.vmap(one)(_constrained(fl, config, cs, y), cs, y, deck[None, :] + _pads3(fl),
                         vehicle_targets(fl, t), vehicle_turns(fl, t))


def _constrained(fl: FleetScenario, config: SimConfig, cs: ControllerState, y):
    """The vehicles with the fleet's constraints of the period whose memory is ``cs`` and
    measurements ``y`` (n, 13): the plans the vehicles publish (:func:`neighbour_plans`) from
    the memory's plans and phases. A fleet of one is the single vehicle's controller (it
    publishes no plan)."""
    vs = fl.vehicles
    if fl.size == 1:
        return vs
    flying, landed = fleet_view(fl, None, None if cs.mission is None else cs.mission.phase)
    flying = flying & jnp.all(jnp.isfinite(y), axis=1)
    plans, valid = neighbour_plans(y, flying, landed, cs.nmpc.plan, vs.ts, config.horizon)
    return with_fleet_constraints(fl, plans, yield_to(fl, valid, flying))


def fleet_feedback(fl: FleetScenario, config: SimConfig, cs: ControllerState, y, deck):
    """The feedback phase of a split fleet period (``config.rti_split``): every vehicle's
    command from the feedback law its last preparation left (:func:`fleet_prepare`), its
    mission and its L1, from the measurements ``y`` (n, 13) and the deck's report ``deck``
    (3,). The law reads no constraint, so the neighbours' plans are not needed before the
    command goes out. Returns ``(u_sat (n, 4), u_mpc, u_l1, phase, p_ref (n, 3), pending)``,
    ``pending`` (:class:`quadjax.controller.Pending`, batched) what :func:`fleet_prepare`
    takes. Followed by :func:`fleet_prepare` it is :func:`fleet_control_period` (split) to
    round-off."""
    vs = fl.vehicles
    t = cs.k[0] * vs.ts[0]

    def one(sc, c, yi, pad, hover, go):
        return feedback_period(sc, config, c, yi, pad, hover=hover, go=go)

    return jax.vmap(one)(vs, cs, y, deck[None, :] + _pads3(fl), vehicle_targets(fl, t),
                         vehicle_turns(fl, t))


def fleet_prepare(fl: FleetScenario, config: SimConfig, cs: ControllerState, pending):
    """The preparation phase of a split fleet period, after the commands of
    :func:`fleet_feedback` went out: each vehicle's next feedback law solved with the
    separation from the plans its neighbours published at the period (from the memory ``cs``
    of before the period and the measurements the feedback took), its L1 stepped with its
    command. Returns ``(result (n,), next memory)``."""
    scs = _constrained(fl, config, cs, pending.y)
    return jax.vmap(lambda sc, c, p: prepare_period(sc, config, c, p))(scs, cs, pending)


_fleet_controller_init = eqx.filter_jit(fleet_controller_init)


def _lane(tree, i: int):
    """Vehicle ``i``'s lane of a tree batched on the vehicle axis."""
    return jax.tree.map(lambda a: a[i], tree)


def _resting(fl: FleetScenario, cs: ControllerState):
    """Whether the vehicle of the memory ``cs`` (one lane) rests on its pad (a contact fleet's
    mission in phase ``down``)."""
    from .touchdown import PHASES

    if not fl.contact:
        return jnp.zeros((), bool)
    return cs.mission.phase == PHASES.index("down")


def vehicle_publish(fl: FleetScenario, config: SimConfig, i: int, cs: ControllerState, y):
    """What vehicle ``i`` publishes to its neighbours at its period, from its own memory ``cs``
    (one lane) and measurement ``y`` (13,): ``(plan (N + 1, 3), resting)``, the positions its
    neighbours keep away from (its NMPC's shifted plan while it flies; resting on its pad,
    where the deck carries it; NaN, which its neighbours ignore, when its measurement or plan
    is not finite) from the period's time on, and whether it rests on its pad (then every
    neighbour keeps away from it, whatever the order). The row of :func:`neighbour_plans` that
    :func:`fleet_control_period` computes for it."""
    resting = _resting(fl, cs)
    flying = ~resting & jnp.all(jnp.isfinite(y))
    plans, valid = neighbour_plans(y[None], flying[None], resting[None], cs.nmpc.plan[None],
                                   fl.vehicles.ts[i][None], config.horizon)
    return jnp.where(valid[0], plans[0], jnp.nan), resting


def vehicle_control_period(fl: FleetScenario, config: SimConfig, i: int, cs: ControllerState,
                           y, deck, plans, resting):
    """Vehicle ``i``'s control period alone (the distributed MPC distributed: each vehicle's
    controller in its own process) from its memory ``cs`` (one lane), its measurement ``y``
    (13,), the deck's report ``deck`` (3,) and what every vehicle published
    (:func:`vehicle_publish`): ``plans`` (n, N + 1, 3) (NaN: none usable; row ``i`` is not
    read) and ``resting`` (n,). Fed its neighbours' publications of the same period it is
    :func:`fleet_control_period`'s lane ``i`` (the tests); returns the same tuple, of one
    vehicle."""
    t = cs.k * fl.vehicles.ts[i]
    pad = deck + _pads3(fl)[i]
    return control_period(_published(fl, i, plans, resting), config, cs, y, pad,
                          vehicle_targets(fl, t)[i], vehicle_turns(fl, t)[i])


def _published(fl: FleetScenario, i: int, plans, resting):
    """Vehicle ``i`` with the fleet's constraints from every vehicle's publication of the
    period (``plans`` (n, N + 1, 3), NaN: none usable; ``resting`` (n,))."""
    vs = fl.vehicles
    if fl.size > 1:
        valid = jnp.all(jnp.isfinite(plans), axis=(1, 2))
        plans = jnp.where(valid[:, None, None], plans, _FAR)
        vs = with_fleet_constraints(fl, plans, yield_to(fl, valid, ~resting))
    return _lane(vs, i)


def vehicle_feedback(fl: FleetScenario, config: SimConfig, i: int, cs: ControllerState, y,
                     deck):
    """The feedback phase of vehicle ``i``'s split period (``config.rti_split``) from its
    memory ``cs`` (one lane), its measurement ``y`` (13,) and the deck's report ``deck`` (3,):
    the command needs no neighbour's plan (they are read by :func:`vehicle_prepare`). Returns
    :func:`fleet_feedback`'s tuple, of one vehicle."""
    t = cs.k * fl.vehicles.ts[i]
    return feedback_period(_lane(fl.vehicles, i), config, cs, y, deck + _pads3(fl)[i],
                     hover=vehicle_targets(fl, t)[i], go=vehicle_turns(fl, t)[i])


def vehicle_prepare(fl: FleetScenario, config: SimConfig, i: int, cs: ControllerState, pending,
                    plans, resting):
    """The preparation phase of vehicle ``i``'s split period, after its command went out: its
    next feedback law solved with the separation from every vehicle's publication of the
    period (``plans``, ``resting``, as :func:`vehicle_control_period`'s). Returns ``(result,
    next memory)``; fed its neighbours' publications of the period, the lane ``i`` of
    :func:`fleet_prepare`."""
    return prepare_period(_published(fl, i, plans, resting), config, cs, pending)


class FleetController:
    """A fleet's controllers as one object stepped once per control period, for a world that is
    not quadjax's plant (MuJoCo: :func:`quadjax.worlds.mujoco.fly_fleet`; a robot's loop): every
    vehicle's NMPC + L1 (and, of a contact fleet, its touchdown mission) in one compiled, vmapped
    step (:func:`fleet_control_period`), the distributed MPC of :func:`simulate_fleet`. The
    fleet's arrays and the controllers' memory cross the compiled program's boundary as flat
    vectors (as :class:`quadjax.Controller`'s do): no Python flatten of the fleet's modules per
    call, nothing recompiled by a new measurement.

    Args:
      fl: one :class:`FleetScenario` (``quadjax.fleet(...)``).
      config: the :class:`quadjax.SimConfig` whose solver options, ``horizon``,
        ``init_iters`` and ``rti_split`` apply (``l1_substeps`` 1: the L1 runs once a period).
        Split, a period is :meth:`feedback` (the commands: each vehicle's feedback law, no
        solve) then :meth:`prepare` (the solves, with the neighbours' plans), as
        :func:`simulate_fleet` runs it with ``rti_split``.

    Attributes:
      last: the last step's parts as NumPy: ``u`` (n, 4), ``u_nmpc``, ``u_l1``, ``p_ref`` (n,
        3), ``phase`` (n,) (indices into ``quadjax.touchdown.PHASES``; 0 without contact).
      stats: ``latency_s`` (per call: measurements in, commands out), ``feedback_s`` /
        ``prepare_s`` (a split controller's phases), ``calls``, ``compile_s``.

    Raises:
      TypeError, ValueError: not a fleet, a batch of fleets, another config, ``l1_substeps > 1``.
    """

    def __init__(self, fl: FleetScenario, config: SimConfig = SimConfig()):
        from jax.flatten_util import ravel_pytree

        cfg = self.config = _resolve(fl, config, "FleetController", False)
        if cfg.l1_substeps != 1:
            fail("FleetController", "l1_substeps", cfg.l1_substeps,
                 "1 (the object runs the L1 once per control period)")
        self.fleet = fl
        self.n = fl.size
        self.ts = float(np.asarray(fl.vehicles.ts)[0])
        self.dtype = dtype = fl.vehicles.x0.dtype
        t0 = time.perf_counter()
        arrays, static = eqx.partition(fl, eqx.is_array)
        flat_arrays, unravel_arrays = ravel_pytree(arrays)
        state0 = _fleet_controller_init(fl, cfg)
        flat_state, unravel_state = ravel_pytree(state0)

        def fl_of(fa):
            return eqx.combine(unravel_arrays(fa), static)

        def pack(u, u_mpc, u_l1, phase, p_ref):
            return jnp.concatenate([u.ravel(), u_mpc.ravel(), u_l1.ravel(), p_ref.ravel(),
                                    phase.astype(u.dtype)])

        def step(fa, fs, y, deck):
            u, u_mpc, u_l1, _, phase, p_ref, nxt = fleet_control_period(
                fl_of(fa), cfg, unravel_state(fs), y, deck)
            return pack(u, u_mpc, u_l1, phase, p_ref), ravel_pytree(nxt)[0]

        def feedback(fa, fs, y, deck):
            *parts, pending = fleet_feedback(fl_of(fa), cfg, unravel_state(fs), y, deck)
            return pack(*parts), pending

        y0, d0 = jnp.asarray(fl.vehicles.x0), jnp.zeros(3, dtype)
        self.split = cfg.rti_split
        self._step = self._feedback = self._prepare = self._pending = None
        if self.split:
            flat_pending, unravel_pending = ravel_pytree(zeros_of(jax.eval_shape(
                lambda fa, fs: feedback(fa, fs, y0, d0)[1], flat_arrays, flat_state)))

            def prepare(fa, fs, fp):
                result, nxt = fleet_prepare(fl_of(fa), cfg, unravel_state(fs),
                                            unravel_pending(fp))
                return result, ravel_pytree(nxt)[0]

            def feedback_flat(fs, y, deck):  # the fleet's numbers its constants (as Controller's)
                packed, pending = feedback(flat_arrays, fs, y, deck)
                return packed, ravel_pytree(pending)[0]

            self._feedback = jax.jit(feedback_flat).lower(flat_state, y0, d0).compile()
            self._prepare = (jax.jit(prepare, donate_argnums=1)
                             .lower(flat_arrays, flat_state, flat_pending).compile())
        else:
            self._step = (jax.jit(step, donate_argnums=1)  # the memory is replaced every period
                          .lower(flat_arrays, flat_state, y0, d0).compile())
        self._arrays, self._initial = flat_arrays, flat_state
        self._unravel_state = unravel_state
        self.reset()
        self.stats = dict(latency_s=[], feedback_s=[], prepare_s=[], calls=0,
                          compile_s=time.perf_counter() - t0)

    def reset(self) -> None:
        """Start a new run: every controller's memory from its converged solve at the start."""
        self._state = jnp.copy(self._initial)  # the step donates its memory
        self._pending = None
        self.last = None

    @property
    def state(self) -> ControllerState:
        """The controllers' memory (batched on the vehicle axis)."""
        return self._unravel_state(self._state)

    def _inputs(self, x, deck, what):
        x = np.asarray(x, float)
        if x.shape != (self.n, 13):
            fail(f"FleetController.{what}", "x", f"shape {x.shape}", f"shape ({self.n}, 13)")
        d = np.asarray(deck, self.dtype)
        if d.shape != (3,):
            fail(f"FleetController.{what}", "deck", f"shape {d.shape}",
                 "shape (3,): the platform centre's world position (m)")
        return x.astype(self.dtype), d

    def step(self, x, deck, t: float | None = None) -> np.ndarray:
        """The rotor thrusts (n, 4) (N, after saturation) for the measurements ``x`` (n, 13) and
        the deck's reported position ``deck`` (3,) (``t``: unused, the period's index counts).
        Split (``config.rti_split``): :meth:`feedback`, then :meth:`prepare` (a robot's loop
        calls the two itself, sending the commands between)."""
        t0 = time.perf_counter()
        if self.split:
            u = self.feedback(x, deck, _account=False)
            self.prepare()
        else:
            x, d = self._inputs(x, deck, "step")
            packed, self._state = self._step(self._arrays, self._state, x, d)
            u = self._unpack(packed)
        self.stats["latency_s"].append(time.perf_counter() - t0)
        self.stats["calls"] += 1
        return u

    def feedback(self, x, deck, t: float | None = None, _account: bool = True) -> np.ndarray:
        """The feedback phase of a split fleet period (``SimConfig(rti_split=True)``): every
        vehicle's command (n, 4) from the law its last :meth:`prepare` left
        (:func:`fleet_feedback`: no solve, no neighbour's plan); send them, then call
        :meth:`prepare`. A preparation not yet run runs first. Arguments as :meth:`step`."""
        if not self.split:
            raise ValueError("FleetController.feedback: this controller solves each period "
                             "whole (build it with SimConfig(rti_split=True) to split it)")
        if self._pending is not None:
            self.prepare()
        t0 = time.perf_counter()
        x, d = self._inputs(x, deck, "feedback")
        packed, self._pending = self._feedback(self._state, x, d)
        u = self._unpack(packed)
        _count_feedback(self.stats, time.perf_counter() - t0, _account)
        return u

    def prepare(self) -> None:
        """The preparation phase of a split fleet period, after the commands of
        :meth:`feedback` went out: each vehicle's next law solved with the separation from the
        plans of the period (:func:`fleet_prepare`). Nothing to do without a pending feedback."""
        if self._pending is None:
            return
        t0 = time.perf_counter()
        _, self._state = self._prepare(self._arrays, self._state, self._pending)
        self._state.block_until_ready()  # done here, not in the next feedback's wait
        self._pending = None
        self.stats["prepare_s"].append(time.perf_counter() - t0)

    def _unpack(self, packed):
        packed = np.asarray(packed)
        n4 = 4 * self.n
        u, u_mpc, u_l1 = (packed[i * n4:(i + 1) * n4].reshape(self.n, 4) for i in range(3))
        p_ref = packed[3 * n4:3 * n4 + 3 * self.n].reshape(self.n, 3)
        phase = packed[3 * n4 + 3 * self.n:].astype(np.int32)
        self.last = dict(u=u, u_nmpc=u_mpc, u_l1=u_l1, p_ref=p_ref, phase=phase)
        return u


def _count_feedback(stats: dict, dt: float, account: bool) -> None:
    """A feedback phase's time in ``stats``; ``account``: also a call's latency (a split step
    counts its feedback and preparation as one call)."""
    stats["feedback_s"].append(dt)
    if account:
        stats["latency_s"].append(dt)
        stats["calls"] += 1


class VehicleController:
    """One vehicle's controller of a fleet, alone: the distributed MPC with each vehicle's
    controller in its own process (``quadjax realtime --fleet``), exchanging what each publishes
    (its plan on ``/cf{i}/plan``). Each period: :meth:`publish` from the vehicle's measurement
    (what its neighbours keep away from), then :meth:`step` with every vehicle's publication of
    the period (:func:`vehicle_control_period`). Fed its neighbours' publications of the same
    period, ``n`` of them are :class:`FleetController` (to round-off: one lane of a ``vmap``
    against the lane alone).

    Args:
      fl: the fleet (every process builds the same one: the pads, the order, the schedule).
      i: the vehicle (0 ... n - 1).
      config: as :class:`FleetController`'s.

    Attributes:
      last, stats: as :class:`FleetController`'s, of the one vehicle (``u`` (4,), ...).
    """

    def __init__(self, fl: FleetScenario, i: int, config: SimConfig = SimConfig()):
        from jax.flatten_util import ravel_pytree

        cfg = self.config = _resolve(fl, config, "VehicleController", False)
        if cfg.l1_substeps != 1:
            fail("VehicleController", "l1_substeps", cfg.l1_substeps,
                 "1 (the object runs the L1 once per control period)")
        if not (isinstance(i, int | np.integer) and 0 <= int(i) < fl.size):
            fail("VehicleController", "i", i, f"a vehicle of the fleet, 0 ... {fl.size - 1}")
        i = int(i)
        self.fleet, self.i, self.n = fl, i, fl.size
        self.horizon = N = cfg.horizon
        self.ts = float(np.asarray(fl.vehicles.ts)[i])
        self.dtype = dtype = fl.vehicles.x0.dtype
        t0 = time.perf_counter()
        arrays, static = eqx.partition(fl, eqx.is_array)
        flat_arrays, unravel_arrays = ravel_pytree(arrays)
        state0 = _lane(_fleet_controller_init(fl, cfg), i)
        flat_state, unravel_state = ravel_pytree(state0)

        def publish(fa, fs, y):
            plan, resting = vehicle_publish(eqx.combine(unravel_arrays(fa), static), cfg, i,
                                            unravel_state(fs), y)
            return jnp.concatenate([plan.ravel(), resting.astype(plan.dtype)[None]])

        def fl_of(fa):
            return eqx.combine(unravel_arrays(fa), static)

        def pack(u, u_mpc, u_l1, result, phase, p_ref):
            return jnp.concatenate([u, u_mpc, u_l1, p_ref, phase.astype(u.dtype)[None],
                                    result.astype(u.dtype)[None]])

        def step(fa, fs, y, deck, plans, resting):
            *parts, nxt = vehicle_control_period(fl_of(fa), cfg, i, unravel_state(fs), y, deck,
                                                 plans, resting)
            return pack(*parts), ravel_pytree(nxt)[0]

        y0, d0 = jnp.asarray(fl.vehicles.x0[i]), jnp.zeros(3, dtype)
        plans0 = jnp.zeros((self.n, N + 1, 3), dtype)
        rest0 = jnp.zeros(self.n, bool)
        self._publish = jax.jit(publish).lower(flat_arrays, flat_state, y0).compile()
        self.split = cfg.rti_split
        self._step = self._feedback = self._prepare = self._pending = None
        if self.split:
            def feedback(fa, fs, y, deck):
                u, u_mpc, u_l1, phase, p_ref, pending = vehicle_feedback(
                    fl_of(fa), cfg, i, unravel_state(fs), y, deck)
                return pack(u, u_mpc, u_l1, jnp.zeros((), jnp.int32), phase, p_ref), pending

            flat_pending, unravel_pending = ravel_pytree(zeros_of(jax.eval_shape(
                lambda fa, fs: feedback(fa, fs, y0, d0)[1], flat_arrays, flat_state)))

            def feedback_flat(fs, y, deck):  # the fleet's numbers its constants
                packed, pending = feedback(flat_arrays, fs, y, deck)
                return packed, ravel_pytree(pending)[0]

            def prepare(fa, fs, fp, plans, resting):
                result, nxt = vehicle_prepare(fl_of(fa), cfg, i, unravel_state(fs),
                                              unravel_pending(fp), plans, resting)
                return result, ravel_pytree(nxt)[0]

            self._feedback = jax.jit(feedback_flat).lower(flat_state, y0, d0).compile()
            self._prepare = (jax.jit(prepare, donate_argnums=1)
                             .lower(flat_arrays, flat_state, flat_pending, plans0, rest0)
                             .compile())
        else:
            self._step = (jax.jit(step, donate_argnums=1)
                          .lower(flat_arrays, flat_state, y0, d0, plans0, rest0).compile())
        self._arrays, self._initial = flat_arrays, flat_state
        self._unravel_state = unravel_state
        self.reset()
        self.stats = dict(latency_s=[], feedback_s=[], prepare_s=[], calls=0,
                          compile_s=time.perf_counter() - t0)

    def reset(self) -> None:
        """Start a new run: the vehicle's memory from its converged solve at the start."""
        self._state = jnp.copy(self._initial)
        self._pending = None
        self.last = None

    @property
    def state(self) -> ControllerState:
        """The vehicle's controller memory (one lane)."""
        return self._unravel_state(self._state)

    def _measurement(self, x):
        x = np.asarray(x, float)
        if x.shape != (13,):
            fail("VehicleController", "x", f"shape {x.shape}", "shape (13,)")
        return x.astype(self.dtype)

    def publish(self, x) -> tuple[np.ndarray, bool]:
        """``(plan (N + 1, 3), resting)``: what this vehicle publishes for the period of its
        measurement ``x`` (13,) (:func:`vehicle_publish`), before its :meth:`step`."""
        out = np.asarray(self._publish(self._arrays, self._state, self._measurement(x)))
        return out[:-1].reshape(self.horizon + 1, 3), bool(out[-1])

    def _publications(self, plans, resting, what):
        plans = np.asarray(plans, self.dtype)
        if plans.shape != (self.n, self.horizon + 1, 3):
            fail(f"VehicleController.{what}", "plans", f"shape {plans.shape}",
                 f"shape ({self.n}, {self.horizon + 1}, 3)")
        return plans, np.asarray(resting, bool).reshape(self.n)

    def step(self, x, deck, plans, resting) -> np.ndarray:
        """The rotor thrusts (4,) (N, after saturation) for the measurement ``x`` (13,), the
        deck's reported position ``deck`` (3,) and every vehicle's publication of the period:
        ``plans`` (n, N + 1, 3), ``resting`` (n,) (row ``i``, this vehicle's own, not read).
        Split (``config.rti_split``): :meth:`feedback`, then :meth:`prepare`."""
        if self.split:
            t0 = time.perf_counter()
            u = self.feedback(x, deck, _account=False)
            self.prepare(plans, resting)
            self.stats["latency_s"].append(time.perf_counter() - t0)
            self.stats["calls"] += 1
            return u
        x = self._measurement(x)
        plans, resting = self._publications(plans, resting, "step")
        t0 = time.perf_counter()
        packed, self._state = self._step(self._arrays, self._state, x,
                                         np.asarray(deck, self.dtype), plans, resting)
        u = self._unpack(packed)  # the program's end: the latency is the solve's
        self.stats["latency_s"].append(time.perf_counter() - t0)
        self.stats["calls"] += 1
        return u

    def feedback(self, x, deck, _account: bool = True) -> np.ndarray:
        """The feedback phase of a split period (``SimConfig(rti_split=True)``): the rotor
        thrusts (4,) from the law the last :meth:`prepare` left (:func:`vehicle_feedback`: no
        solve, no neighbour's plan needed); send them, then :meth:`prepare` with the period's
        publications. A preparation not yet run is an error (it needs the plans)."""
        if not self.split:
            raise ValueError("VehicleController.feedback: this controller solves each period "
                             "whole (build it with SimConfig(rti_split=True) to split it)")
        if self._pending is not None:
            raise ValueError("VehicleController.feedback: the last period's prepare(plans, "
                             "resting) has not run")
        x = self._measurement(x)
        t0 = time.perf_counter()
        packed, self._pending = self._feedback(self._state, x, np.asarray(deck, self.dtype))
        u = self._unpack(packed)
        _count_feedback(self.stats, time.perf_counter() - t0, _account)
        return u

    def prepare(self, plans, resting) -> None:
        """The preparation phase of a split period, after the command of :meth:`feedback`
        went out: the next law solved with every vehicle's publication of the period
        (``plans``, ``resting`` as :meth:`step`'s; :func:`vehicle_prepare`)."""
        if self._pending is None:
            raise ValueError("VehicleController.prepare: no feedback of the period to prepare "
                             "after")
        plans, resting = self._publications(plans, resting, "prepare")
        t0 = time.perf_counter()
        result, self._state = self._prepare(self._arrays, self._state, self._pending, plans,
                                            resting)
        self._pending = None
        self.last["result"] = int(result)
        self.stats["prepare_s"].append(time.perf_counter() - t0)

    def _unpack(self, packed):
        packed = np.asarray(packed)
        self.last = dict(u=packed[0:4], u_nmpc=packed[4:8], u_l1=packed[8:12],
                         p_ref=packed[12:15], phase=int(packed[15]), result=int(packed[16]))
        return packed[0:4]
