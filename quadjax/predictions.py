"""The NMPC's prediction models by name: one registry of small factories.

A scenario's NMPC predicts with the stock :class:`quadjax.QuadrotorModel` unless it names another
structure: ``scenario(name, prediction="lag_aware")``. Each name of :data:`PREDICTIONS` is a factory
``(PredictionRequest) -> Prediction``, so ``scenario()`` and the sweeps (``prediction = [...]``
in a sweep config) read the same table, and a user adds a structure of their own with
:func:`register_prediction` instead of another boolean::

    qj.register_prediction("heavy_guess", lambda req: qj.Prediction(MyModel()))
    qj.scenario("landing_l1_ge", prediction="heavy_guess")

The built-in names:

- ``"stock"``: the thesis' model (``model=None``: the NMPC's default).
- ``"lag_aware"``: :class:`quadjax.MotorLagModel`, the rotor thrusts as states lagging by the
  model's ``motor_time_constant``; the four thrust states get zero weight.
- ``"ground_effect"``: :class:`quadjax.GroundEffectModel` above the deck, and ``u_ref = "hover"``
  becomes the thrust that hovers at the landing reference in that model.
- ``"cooperative"``: :class:`quadjax.CooperativeModel`, the quadrotor relative to the deck plus the
  UGV within ``ugv_accel_max`` / ``ugv_yaw_rate_max`` (landing scenarios only).
- ``"offset_free"``: :class:`quadjax.model.DisturbedModel`, whose force the loop sets every step
  from the L1's unmatched estimate.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

import jax.numpy as jnp

from .cooperative import CooperativeModel, check_cooperative, ugv_model
from .environment import ground_effect
from .model import DisturbedModel, GroundEffectModel, MotorLagModel, QuadrotorModel
from .params import QuadParams, hover_thrust

__all__ = ["Prediction", "PredictionRequest", "PREDICTIONS", "register_prediction",
           "prediction_names"]


@dataclasses.dataclass(frozen=True)
class PredictionRequest:
    """What a factory may read of the scenario being built.

    kind: ``"landing"`` or ``"hover"``. settings: the scenario's resolved settings (``DEFAULTS``
    with the overrides: ``deck_height``, ``u_ref``, ``ugv_accel_max``, ...). vehicle: the NMPC's
    ``QuadParams``. landing_height: the reference height above the deck (m). dtype: the float
    dtype of the scenario's arrays.
    """

    kind: str
    settings: Mapping
    vehicle: QuadParams
    landing_height: Any
    dtype: Any


@dataclasses.dataclass(frozen=True)
class Prediction:
    """What a factory returns: the NMPC's ``model`` (``None``: the stock model) and ``u_ref``
    (``None``: the scenario's own input reference)."""

    model: QuadrotorModel | None = None
    u_ref: Any = None


def _stock(req: PredictionRequest) -> Prediction:
    return Prediction()


def _lag_aware(req: PredictionRequest) -> Prediction:
    return Prediction(MotorLagModel())


def _ground_effect(req: PredictionRequest) -> Prediction:
    deck = jnp.asarray(0.0 if req.kind == "hover" else req.settings["deck_height"], req.dtype)
    model = GroundEffectModel(surface_height=deck)
    u_ref = req.settings["u_ref"]
    if isinstance(u_ref, str) and u_ref == "hover":
        # the input the prediction needs to hover at the reference: thrust the cushion carries is
        # not a deviation to penalise (else R pulls the vehicle below the reference)
        cushion = ground_effect(jnp.asarray(req.landing_height, req.dtype), req.vehicle)
        return Prediction(model, jnp.full(4, hover_thrust(req.vehicle) / cushion, req.dtype))
    return Prediction(model)


def _cooperative(req: PredictionRequest) -> Prediction:
    check_cooperative("scenario()", req.kind)
    ugv = ugv_model(req.settings["ugv_accel_max"], req.settings["ugv_yaw_rate_max"])
    return Prediction(CooperativeModel(ugv=ugv))


def _offset_free(req: PredictionRequest) -> Prediction:
    return Prediction(DisturbedModel())


#: name -> factory ``(PredictionRequest) -> Prediction``; extend with :func:`register_prediction`
PREDICTIONS: dict[str, Callable[[PredictionRequest], Prediction]] = {
    "stock": _stock,
    "lag_aware": _lag_aware,
    "ground_effect": _ground_effect,
    "cooperative": _cooperative,
    "offset_free": _offset_free,
}
_BUILTIN = tuple(PREDICTIONS)


def register_prediction(name: str, factory: Callable[[PredictionRequest], Prediction]) -> None:
    """Add a prediction structure under ``name`` (then ``scenario(..., prediction=name)`` and
    ``prediction = name`` in a sweep config use it).

    Args:
        name: a new name (a built-in one cannot be replaced).
        factory: ``(PredictionRequest) -> Prediction``, called once per scenario built.

    Raises:
        ValueError: ``name`` is a built-in name or not an identifier.
        TypeError: ``factory`` is not callable.
    """
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"register_prediction(): name = {name!r} violates the rule: an identifier")
    if name in _BUILTIN:
        raise ValueError(
            f"register_prediction(): name = {name!r} violates the rule: not a built-in name "
            f"({', '.join(_BUILTIN)})"
        )
    if not callable(factory):
        raise TypeError(f"register_prediction(): factory = {factory!r} violates the rule: callable")
    PREDICTIONS[name] = factory


def prediction_names() -> list[str]:
    """The registered prediction names, built-in first."""
    return list(PREDICTIONS)
