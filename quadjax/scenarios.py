"""The scenarios of chapter 5, with the thesis' tables as defaults (Tables 5.1-5.3, sections 5.1-5.5).

Values the thesis does not give are the defaults of ``DEFAULTS`` (see the README's model notes).
Every scenario is a ``Scenario`` of arrays, so all of them stack into one vmapped run.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .closed_loop import Scenario
from .dynamics import hover_state
from .environment import ugv
from .l1 import l1_params
from .nmpc import nmpc_params
from .params import crazyflie

__all__ = ["SCENARIOS", "DEFAULTS", "scenario", "scenarios", "stack"]

#: Choices where the thesis is silent; each is an override of ``scenario()``.
DEFAULTS = dict(
    ts=0.01,  # Table 5.2
    speed=0.5,  # section 5.2
    deck_height=0.25,  # UGV deck above the ground (m); not given in the thesis
    platform_half_size=(0.5, 0.5),  # deck footprint (m); not given
    landing_height=0.05,  # reference above the deck (m): "slightly above the UGV platform"
    crash_speed=0.5,  # touchdown speed (m/s) beyond which contact is a crash
    r=1000.0,  # input weight (N^-2) on the deviation from hover thrust (README: model notes)
    u_ref="hover",
    terminal_scale=1.0,
    l1_a=1.0,
    l1_cutoff=15.0,
    t_min=None,  # None: the thesis' -t_max
)

#: name -> (description, settings)
SCENARIOS = {
    "hover": ("5.1 hover from the ground to [0, 0, 5], NMPC", dict(kind="hover")),
    "landing_nmpc": ("5.2 landing at 0.5 m/s, no ground effect, NMPC", dict(ge=False, l1=False)),
    "landing_nmpc_ge": ("5.2 landing at 0.5 m/s with ground effect, NMPC", dict(ge=True, l1=False)),
    "landing_l1_ge": (
        "5.2 landing at 0.5 m/s with ground effect, NMPC + L1",
        dict(ge=True, l1=True),
    ),
    "fast_nmpc_ge": (
        "5.3 landing at 1.5 m/s with ground effect, NMPC",
        dict(ge=True, l1=False, speed=1.5),
    ),
    "fast_l1_ge": (
        "5.3 landing at 1.5 m/s with ground effect, NMPC + L1",
        dict(ge=True, l1=True, speed=1.5),
    ),
    "heavy_nmpc_ge": (
        "5.4 plant mass 2 m, ground effect, NMPC",
        dict(ge=True, l1=False, mass_factor=2.0),
    ),
    "heavy_l1_ge": (
        "5.4 plant mass 2 m, ground effect, NMPC + L1",
        dict(ge=True, l1=True, mass_factor=2.0),
    ),
    "rotor_nmpc_ge": (
        "5.5 rotor 4 at 50 %, ground effect, NMPC",
        dict(ge=True, l1=False, rotor4=0.5),
    ),
    "rotor_l1_ge": (
        "5.5 rotor 4 at 50 %, ground effect, NMPC + L1",
        dict(ge=True, l1=True, rotor4=0.5),
    ),
}


def scenario(name: str, **overrides) -> Scenario:
    """Build a named scenario. ``overrides`` replace entries of ``DEFAULTS`` (e.g. ``r=0.5``,
    ``landing_height=0.1``, ``speed=1.0``, ``l1_cutoff=10.0``) or the scenario's own settings
    (``ge``, ``l1``, ``speed``, ``mass_factor``, ``rotor4``). Raises ``ValueError`` for an unknown
    name or override, or an invalid value."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    own = dict(
        kind="landing", ge=False, l1=False, speed=DEFAULTS["speed"], mass_factor=1.0, rotor4=1.0
    )
    own.update(SCENARIOS[name][1])
    cfg = dict(DEFAULTS)
    unknown = set(overrides) - set(cfg) - set(own)
    if unknown:
        raise ValueError(
            f"scenario(): unknown override(s) {sorted(unknown)}; known: "
            f"{sorted(set(cfg) | set(own) - {'kind'})}"
        )
    for k, v in overrides.items():
        (own if k in own else cfg)[k] = v
    if own["mass_factor"] <= 0:
        raise ValueError(f"scenario(): mass_factor = {own['mass_factor']} violates the rule: > 0")
    if cfg["landing_height"] < 0:
        raise ValueError(f"scenario(): landing_height = {cfg['landing_height']} violates: >= 0")

    model = crazyflie() if cfg["t_min"] is None else crazyflie(t_min=cfg["t_min"])
    dtype = model.mass.dtype
    if own["kind"] == "hover":
        # Table 5.2: from the origin at rest to [0, 0, 5]; a fixed target, no UGV motion, no ground
        # effect (the thesis introduces it in 5.2)
        env = ugv(model, speed=0.0, deck_height=0.0, ground_effect=False)
        x0 = hover_state((0.0, 0.0, 0.0), dtype)
        landing_height = 5.0
    else:
        env = ugv(
            model,
            speed=own["speed"],
            deck_height=cfg["deck_height"],
            platform_half_size=cfg["platform_half_size"],
            ground_effect=own["ge"],
            rotor_gain=(1.0, 1.0, 1.0, own["rotor4"]),
            mass=own["mass_factor"] * model.mass,
        )
        x0 = hover_state((2.0, 0.0, 5.0), dtype)  # Table 5.3
        landing_height = cfg["landing_height"]
    return Scenario(
        x0=x0,
        model=model,
        env=env,
        nmpc=nmpc_params(
            model, r=cfg["r"], u_ref=cfg["u_ref"], terminal_scale=cfg["terminal_scale"]
        ),
        l1=l1_params(a=cfg["l1_a"], cutoff=cfg["l1_cutoff"], gain=1.0 if own["l1"] else 0.0),
        ts=jnp.asarray(cfg["ts"], dtype),
        landing_height=jnp.asarray(landing_height, dtype),
        crash_speed=jnp.asarray(cfg["crash_speed"], dtype),
    )


def stack(items) -> Scenario:
    """Stack scenarios along a new leading axis (for ``simulate_batch`` / ``jax.vmap``)."""
    return jax.tree.map(lambda *a: jnp.stack(a), *items)


def scenarios(names=None, **overrides) -> Scenario:
    """The named scenarios (all of ``SCENARIOS`` by default) stacked, with shared ``overrides``."""
    names = list(SCENARIOS) if names is None else list(names)
    return stack([scenario(n, **overrides) for n in names])
