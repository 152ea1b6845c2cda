"""Validation at the boundary (``quadjax.validation``): property tests of every public constructor.

Two properties for each constructor and entry point: (a) generated valid values never raise and
round-trip (the field holds the value given, converted to float); (b) every kind of bad value
(NaN, inf, out of range, wrong shape, bool / complex dtype, an inconsistent pair) raises
``ValueError`` / ``TypeError`` whose message names the field and says ``violates the rule``.
The oracle of (a) is the generated value itself; of (b), the rule written in the docstrings.

Everything here is eager construction: no closed loop runs and no solver compiles (the
``solve_ocp`` cases all fail validation, which runs before tracing).
"""

import dataclasses
import functools
import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import quadjax as qj
from quadjax import params as params_mod
from quadjax import validation as v
from quadjax.environment import GROUND_EFFECT_MIN_RATIO
from quadjax.l1 import MAX_A_TS
from quadjax.params import RHO_MAX

FEW = settings(max_examples=30, deadline=None)
NAN, INF = float("nan"), float("inf")
PARAMS = qj.crazyflie()
BAD = (ValueError, TypeError)


def _finite(lo, hi):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False, allow_subnormal=False)


def _assert_names(err, field):
    """The message names the field (as a word) and the rule."""
    msg = str(err.value)
    assert re.search(rf"(?<![A-Za-z_]){re.escape(field)}(?![A-Za-z_])", msg), msg
    assert "violates the rule" in msg, msg


def _raises(field, fn, *args, error=BAD, **kwargs):
    with pytest.raises(error) as err:
        fn(*args, **kwargs)
    _assert_names(err, field)
    return err


# -------------------------------------------------------------------------------------------------
# the helpers
def test_message_format():
    with pytest.raises(ValueError) as err:
        v.fail("QuadParams", "mass", -1.0, "mass > 0")
    assert str(err.value) == "QuadParams.mass = -1.0 violates the rule: mass > 0"
    with pytest.raises(TypeError) as err:
        v.fail("ugv()", "speed", np.array([1.0, 2.0]), "a scalar", TypeError)
    assert str(err.value) == "ugv(): speed = [1.0, 2.0] violates the rule: a scalar"
    with pytest.raises(ValueError, match=r"<array shape \(20,\) dtype float64>"):
        v.fail("A", "x", np.zeros(20), "small")


def test_concrete_alias_and_tracers():
    assert params_mod._concrete is v.concrete
    np.testing.assert_array_equal(v.concrete((1.0, 2.0)), [1.0, 2.0])
    assert v.concrete([[1.0], [1.0, 2.0]]) is None  # ragged

    def inside(x):
        assert v.concrete(x) is None and v.concrete((1.0, x)) is None
        assert v.is_traced((1.0, (2.0, x))) and not v.is_traced((1.0, 2.0))
        # values of tracers are not checked; shapes and dtypes are
        v.check_finite("A", "x", x)
        v.check_range("A", "x", x, "x > 0", lambda a: a > 0)
        v.check_shape("A", "x", x, ())
        with pytest.raises(ValueError, match=r"A\.x = <traced float64\[\]> violates the rule"):
            v.check_shape("A", "x", x, (3,))
        return x

    jax.jit(inside)(jnp.asarray(NAN))
    jax.vmap(inside)(jnp.asarray([-1.0, NAN]))


@FEW
@given(st.lists(st.integers(0, 3), max_size=4).map(tuple), st.integers(0, 2))
def test_check_shape_matches_numpy(shape, k):
    """``(..., *tail)`` accepts exactly the shapes that end in ``tail``; ``[a, b]`` either one."""
    a = np.zeros(shape)
    tail = shape[len(shape) - k :] if k <= len(shape) else (1,) * k
    v.check_shape("A", "x", a, shape)
    v.check_shape("A", "x", a, [(7,), shape])
    ok = shape[len(shape) - len(tail) :] == tail
    if ok:
        v.check_shape("A", "x", a, (..., *tail))
    else:
        _raises("x", v.check_shape, "A", "x", a, (..., *tail), error=ValueError)
    _raises("x", v.check_shape, "A", "x", a, shape + (5,), error=ValueError)


DTYPES = [np.float16, np.float32, np.float64, np.int8, np.int32, np.int64, bool, np.complex128]


@FEW
@given(st.sampled_from(DTYPES), st.lists(st.integers(1, 3), max_size=2).map(tuple))
def test_dtype_rules(dtype, shape):
    a = np.ones(shape, dtype)
    floating = np.issubdtype(dtype, np.floating)
    real = floating or np.issubdtype(dtype, np.integer)
    for check, passes in ((v.check_float_dtype, floating), (v.check_real_dtype, real)):
        if passes:
            check("A", "x", a)
            check("A", "x", jnp.asarray(a))
        else:
            _raises("x", check, "A", "x", a, error=TypeError)


@pytest.mark.parametrize("value", [True, (1.0, True), "fast", None, 1j, [[1.0], [1.0, 2.0]]])
def test_real_dtype_rejects_non_numbers(value):
    _raises("x", v.check_real_dtype, "A", "x", value, error=TypeError)


def test_python_numbers():
    v.check_real_dtype("A", "x", 3)
    v.check_float_dtype("A", "x", 3.0)
    _raises("x", v.check_float_dtype, "A", "x", 3, error=TypeError)
    v.check_bool("A", "x", np.bool_(True))
    v.check_bool("A", "x", 1, allow_01=True)
    for bad in (1, 0.0, "yes", None):
        _raises("x", v.check_bool, "A", "x", bad, error=TypeError)
    _raises("x", v.check_bool, "A", "x", 2, allow_01=True, error=TypeError)


def test_rho_max_is_where_3_1_9_diverges_at_the_clamp():
    """``T_in / T_out = 1 - rho (r / (4 z))^2`` at ``z = 0.8 r`` reaches 0 exactly at ``RHO_MAX``."""
    assert RHO_MAX == pytest.approx((4.0 * GROUND_EFFECT_MIN_RATIO) ** 2, rel=1e-15)
    assert 1.0 - RHO_MAX * (1.0 / (4.0 * 0.8)) ** 2 == pytest.approx(0.0, abs=1e-15)
    factor = float(qj.ground_effect(0.0, qj.crazyflie(rho=RHO_MAX * (1.0 - 1e-6))))
    assert math.isfinite(factor) and factor > 1e5  # just below: finite, however large


# -------------------------------------------------------------------------------------------------
# QuadParams / crazyflie
#: the rotors as motors (finite scalars) and their speed limits (+-inf allowed, NaN never)
MOTOR = ("motor_time_constant", "motor_spin_down_ratio", "thrust_coefficient", "rotor_speed_step")
LIMITS = ("rotor_speed_min", "rotor_speed_max")
SCALARS = ("mass", "arm_length", "rotor_radius", "c_tau", "drag", "gravity", "rho") + MOTOR
POSITIVE = (
    "mass",
    "arm_length",
    "rotor_radius",
    "c_tau",
    "gravity",
    "inertia",
    "motor_spin_down_ratio",
    "thrust_coefficient",
)
NONNEGATIVE = ("drag", "rho", "motor_time_constant", "rotor_speed_step")
ALL_FIELDS = SCALARS + ("inertia", "t_min", "t_max")


@st.composite
def vehicles(draw):
    """A valid set of every ``QuadParams`` field: the rotors lift the weight, ``t_min < t_max``."""
    mass = draw(_finite(0.005, 2.0))
    gravity = draw(st.one_of(_finite(1.0, 25.0), st.integers(1, 25)))
    vector_box = draw(st.booleans())
    lift = draw(st.lists(_finite(1.05, 5.0), min_size=4, max_size=4))
    t_max = [f * mass * gravity / 4.0 for f in lift]
    t_max = tuple(t_max) if vector_box else min(t_max)
    frac = draw(_finite(-1.0, 0.99))
    t_min = frac * np.asarray(t_max)
    k_f = draw(_finite(1e-9, 1e-5))
    # the speed limit lifts the weight: 4 k_f w_max^2 > m g, or no limit
    w_lift = math.sqrt(mass * gravity / (4.0 * k_f))
    w_max = draw(st.one_of(st.just(INF), _finite(1.05, 5.0).map(lambda f: f * w_lift)))
    w_min = draw(st.one_of(st.just(-INF), _finite(-2.0, 0.99).map(lambda f: f * w_lift)))
    return dict(
        mass=mass,
        arm_length=draw(_finite(0.01, 1.0)),
        rotor_radius=draw(_finite(0.002, 0.3)),
        inertia=tuple(draw(st.lists(_finite(1e-7, 1.0), min_size=3, max_size=3))),
        c_tau=draw(_finite(1e-5, 0.1)),
        drag=draw(st.one_of(st.just(0), _finite(0.0, 1.0))),
        gravity=gravity,
        t_min=tuple(t_min) if vector_box else float(t_min),
        t_max=t_max,
        rho=draw(_finite(0.0, RHO_MAX * (1 - 1e-9))),
        motor_time_constant=draw(st.one_of(st.just(0), _finite(0.0, 0.5))),
        motor_spin_down_ratio=draw(_finite(1e-2, 1e2)),
        thrust_coefficient=k_f,
        rotor_speed_min=w_min,
        rotor_speed_max=w_max,
        rotor_speed_step=draw(st.one_of(st.just(0), _finite(0.0, 100.0))),
    )


@FEW
@given(vehicles())
def test_valid_vehicles_round_trip(fields):
    p = qj.crazyflie(**fields)
    for name, value in fields.items():
        got = getattr(p, name)
        assert got.dtype == jnp.float64, name
        np.testing.assert_array_equal(got, np.asarray(value, np.float64), err_msg=name)
    # the container accepts the same values as float arrays, and a stacked batch of them
    arrays = {k: jnp.asarray(x, jnp.float64) for k, x in fields.items()}
    qj.QuadParams(**arrays)
    qj.QuadParams(**{k: jnp.stack([a, a]) for k, a in arrays.items()})


@FEW
@given(st.sampled_from(SCALARS + ("inertia",)), _finite(0.5, 2.0))
def test_single_overrides_round_trip(field, scale):
    """One field scaled around the preset (mass and gravity within the lift margin of 2.6)."""
    value = scale * np.asarray(getattr(PARAMS, field))
    if field == "rho":
        value = min(float(value), RHO_MAX * 0.99)
    p = qj.crazyflie(**{field: value})
    np.testing.assert_array_equal(getattr(p, field), value)
    np.testing.assert_array_equal(p.t_min, -p.t_max)


def _vector(field):
    return field == "inertia"


@FEW
@given(st.sampled_from(ALL_FIELDS), st.sampled_from([NAN, INF, -INF]), st.integers(0, 3))
def test_nonfinite_vehicle_values_raise(field, bad, index):
    value = np.array(getattr(PARAMS, field), ndmin=1 if field == "inertia" else 0)
    value = value.copy()
    if value.ndim:
        value[index % value.size] = bad
    else:
        value = bad
    _raises(field, qj.crazyflie, error=ValueError, **{field: value})


@FEW
@given(st.sampled_from(POSITIVE + NONNEGATIVE), _finite(-1e3, 0.0), st.integers(0, 2))
def test_out_of_range_vehicle_values_raise(field, x, index):
    if field in NONNEGATIVE:
        x = min(x, -1e-12)  # zero is allowed there
    if field == "inertia":
        value = list(PARAMS.inertia.tolist())
        value[index] = x
    else:
        value = x
    _raises(field, qj.crazyflie, error=ValueError, **{field: value})


@FEW
@given(_finite(RHO_MAX, 1e6))
def test_rho_at_or_above_the_clamp_limit_raises(rho):
    err = _raises("rho", qj.crazyflie, rho=rho, error=ValueError)
    assert "10.24" in str(err.value)


SHAPES = {"inertia": [(3,)], "t_min": [(), (4,)], "t_max": [(), (4,)]}


@FEW
@given(st.sampled_from(LIMITS), st.sampled_from([-INF, INF, NAN]), st.sampled_from(["", "plant_"]))
def test_speed_limits_take_infinities_but_never_nan(field, x, prefix):
    """+-inf is "no limit"; NaN is refused, and so is a limit that leaves no room (min = +inf,
    max = -inf: ``rotor_speed_min < rotor_speed_max`` fails)."""
    build = functools.partial(qj.scenario, "hover") if prefix else qj.crazyflie
    kw = {prefix + field: x}
    if math.isnan(x):
        _raises(field, build, error=ValueError, **kw)
    elif (field == "rotor_speed_min") == (x > 0):
        _raises("rotor_speed_min", build, error=ValueError, **kw)
    else:
        build(**kw)


@FEW
@given(vehicles(), _finite(0.0, 1.0))
def test_speed_limits_out_of_order_raise(fields, gap):
    w_max = fields["rotor_speed_max"]
    w_max = 1e4 if math.isinf(w_max) else w_max
    fields.update(rotor_speed_max=w_max, rotor_speed_min=w_max + gap * abs(w_max))
    _raises("rotor_speed_min", qj.crazyflie, error=ValueError, **fields)


@FEW
@given(vehicles(), _finite(0.05, 1.0))
def test_speed_limit_that_cannot_lift_the_weight_raises(fields, fraction):
    """``4 k_f w_max^2 <= m g``: the limit at ``sqrt(fraction)`` of the speed that just lifts."""
    w_lift = math.sqrt(fields["mass"] * fields["gravity"] / (4.0 * fields["thrust_coefficient"]))
    fields.update(rotor_speed_min=-INF, rotor_speed_max=math.sqrt(fraction) * w_lift)
    err = _raises("rotor_speed_max", qj.crazyflie, error=ValueError, **fields)
    assert "lift the weight" in str(err.value)


@FEW
@given(st.sampled_from(ALL_FIELDS + LIMITS), st.lists(st.integers(1, 5), max_size=3).map(tuple))
def test_wrong_shapes_raise(field, shape):
    if shape in SHAPES.get(field, [()]):
        shape = shape + (2,)
    value = np.full(shape, np.mean(getattr(PARAMS, field)))
    _raises(field, qj.crazyflie, error=ValueError, **{field: value})


@FEW
@given(st.sampled_from(ALL_FIELDS + LIMITS), st.sampled_from(["bool", "complex", "str", "none"]))
def test_bad_dtypes_raise(field, kind):
    good = np.asarray(getattr(PARAMS, field))
    value = {
        "bool": np.ones(good.shape, bool),
        "complex": good + 0j,
        "str": "heavy",
        "none": None if field != "t_min" else "low",  # t_min=None means "-t_max"
    }[kind]
    _raises(field, qj.crazyflie, error=TypeError, **{field: value})


@FEW
@given(vehicles(), _finite(0.0, 1.0))
def test_t_min_not_below_t_max_raises(fields, gap):
    t_max = np.asarray(fields["t_max"])
    fields["t_min"] = t_max + gap * np.abs(t_max)  # t_min >= t_max
    _raises("t_min", qj.crazyflie, error=ValueError, **fields)


@FEW
@given(vehicles(), _finite(0.05, 0.99))
def test_rotors_that_cannot_lift_the_weight_raise(fields, fraction):
    """``sum(t_max) <= m g``: scale the box down to ``fraction`` of the weight (below 1: at
    exactly the weight the rescaled sum can round to one ulp above it, a box that does lift)."""
    weight = fields["mass"] * fields["gravity"]
    t_max = np.asarray(fields["t_max"], float)
    total = t_max.sum() if t_max.ndim else 4.0 * t_max
    fields["t_max"] = t_max * (fraction * weight / total)
    fields["t_min"] = 0.0 * t_max - 1.0
    _raises("t_max", qj.crazyflie, error=ValueError, **fields)


def test_container_rejects_integer_and_bool_leaves():
    fields = {k: jnp.asarray(getattr(PARAMS, k)) for k in ALL_FIELDS}
    qj.QuadParams(**fields)
    _raises("gravity", qj.QuadParams, error=TypeError, **{**fields, "gravity": jnp.asarray(10)})
    _raises("mass", qj.QuadParams, error=TypeError, **{**fields, "mass": jnp.asarray(True)})
    bad_inertia = jnp.ones((3, 2)) * 1e-5
    _raises("inertia", qj.QuadParams, error=ValueError, **{**fields, "inertia": bad_inertia})


def test_python_int_overrides_are_converted():
    p = qj.crazyflie(gravity=10, drag=0, t_min=0)
    assert p.gravity.dtype == jnp.float64 and float(p.gravity) == 10.0
    assert float(p.drag) == 0.0 and float(p.t_min) == 0.0


def test_tracers_skip_values_but_not_shapes():
    masses = jnp.asarray([0.02, NAN])  # NaN inside vmap is not checked
    np.testing.assert_array_equal(jax.vmap(lambda m: qj.crazyflie(mass=m))(masses).mass, masses)
    with pytest.raises(ValueError, match=r"QuadParams\.inertia = <traced.*violates the rule"):
        jax.vmap(lambda i: qj.crazyflie(inertia=i))(jnp.ones((2, 2)))


# -------------------------------------------------------------------------------------------------
# L1Params / l1_params
def _l1_values():
    return st.fixed_dictionaries(
        {},
        optional=dict(
            a=st.one_of(_finite(1e-3, 150.0), st.integers(1, 150)),
            cutoff=st.one_of(_finite(1e-3, 1e3), st.integers(1, 1000)),
            gain=st.one_of(_finite(0.0, 1.0), st.sampled_from([0, 1])),
        ),
    )


@FEW
@given(_l1_values())
def test_valid_l1_params_round_trip(kw):
    p = qj.l1_params(**kw)
    for name, value in kw.items():
        assert getattr(p, name).dtype == jnp.float64
        np.testing.assert_array_equal(getattr(p, name), float(value), err_msg=name)


@FEW
@given(st.lists(st.integers(1, 3), max_size=2).map(tuple), _finite(0.1, 10.0))
def test_l1_container_accepts_batches(shape, a):
    """Any shape passes the container (a batch for vmap); only the builder insists on scalars."""
    qj.L1Params(a=jnp.full(shape, a), cutoff=jnp.full(shape, 15.0), gain=jnp.full(shape, 0.5))


L1_BAD = {
    "a": [0.0, -1.0, -1e-9],
    "cutoff": [0.0, -5.0],
    "gain": [-0.5, 1.0 + 1e-9, 2.0],
}


@FEW
@given(st.sampled_from([(k, x) for k, xs in L1_BAD.items() for x in xs]))
def test_l1_out_of_range_raises(case):
    field, x = case
    _raises(field, qj.l1_params, error=ValueError, **{field: x})
    _raises(field, qj.L1Params, error=ValueError, **{**_l1_arrays(), field: jnp.asarray(x)})


def _l1_arrays():
    return dict(a=jnp.asarray(1.0), cutoff=jnp.asarray(15.0), gain=jnp.asarray(1.0))


@FEW
@given(
    st.sampled_from(["a", "cutoff", "gain"]),
    st.sampled_from(["nan", "inf", "shape", "bool", "complex", "int leaf"]),
)
def test_l1_bad_values_raise(field, kind):
    if kind == "int leaf":  # the container holds floats only; the builder converts ints
        _raises(field, qj.L1Params, error=TypeError, **{**_l1_arrays(), field: jnp.asarray(1)})
        return
    value = {
        "nan": NAN,
        "inf": INF,
        "shape": (0.5, 0.5),
        "bool": True,
        "complex": 0.5 + 0j,
    }[kind]
    error = TypeError if kind in ("bool", "complex") else ValueError
    _raises(field, qj.l1_params, error=error, **{field: value})


@FEW
@given(_finite(1e-3, 1.0), _finite(1.0, 100.0))
def test_l1_rate_too_fast_for_the_sample_time_raises(ts, margin):
    """The pair ``a * ts >= MAX_A_TS`` is rejected where both are known (``l1_control``)."""
    a = margin * MAX_A_TS / ts
    x = qj.hover_state((0.0, 0.0, 1.0))
    state = qj.l1_init(x)
    with pytest.raises(ValueError) as err:
        qj.l1_control(state, x, PARAMS, qj.l1_params(a=a), ts)
    assert "a * ts" in str(err.value) and "violates the rule" in str(err.value)
    for bad_ts in (0.0, -ts, NAN, INF):
        _raises("ts", qj.l1_control, state, x, PARAMS, qj.l1_params(), bad_ts, error=ValueError)
        u = jnp.zeros(4)
        _raises("ts", qj.l1_predict, state, x, u, PARAMS, qj.l1_params(), bad_ts, error=ValueError)
    _raises("ts", qj.l1_control, state, x, PARAMS, qj.l1_params(), (ts, ts), error=ValueError)


# -------------------------------------------------------------------------------------------------
# Environment / ugv
@st.composite
def ugv_args(draw):
    angle = draw(_finite(-math.pi, math.pi))
    scale = draw(_finite(0.1, 100.0))
    return dict(
        speed=draw(st.one_of(_finite(0.0, 10.0), st.integers(0, 10))),
        heading=(scale * math.cos(angle), scale * math.sin(angle)),
        deck_height=draw(_finite(0.0, 3.0)),
        position0=tuple(draw(st.lists(_finite(-100.0, 100.0), min_size=2, max_size=2))),
        platform_half_size=tuple(draw(st.lists(_finite(0.0, 5.0), min_size=2, max_size=2))),
        ground_effect=draw(st.booleans()),
        rotor_gain=tuple(draw(st.lists(_finite(0.0, 1.5), min_size=4, max_size=4))),
    )


@FEW
@given(ugv_args())
def test_valid_ugv_round_trips(kw):
    env = qj.ugv(PARAMS, **kw)
    h = np.asarray(kw["heading"]) / np.linalg.norm(kw["heading"])
    np.testing.assert_allclose(env.ugv_velocity, [*(kw["speed"] * h), 0.0], rtol=1e-14, atol=0)
    np.testing.assert_array_equal(env.ugv_position0, [*kw["position0"], kw["deck_height"]])
    np.testing.assert_array_equal(env.platform_half_size, kw["platform_half_size"])
    np.testing.assert_array_equal(env.rotor_gain, kw["rotor_gain"])
    np.testing.assert_array_equal(env.ground_effect_gain, float(kw["ground_effect"]))
    assert all(leaf.dtype == jnp.float64 for leaf in jax.tree.leaves(env))
    # the container takes a stacked batch of the same values
    qj.Environment(**{f.name: jnp.stack([getattr(env, f.name)] * 2) for f in _fields(env)})


def _fields(module):
    return dataclasses.fields(module)


UGV_VECTORS = {"heading": 2, "position0": 2, "platform_half_size": 2, "rotor_gain": 4}
UGV_NUMBERS = ("speed", "deck_height", *UGV_VECTORS)


@FEW
@given(
    st.sampled_from(UGV_NUMBERS),
    st.sampled_from(["nan", "inf", "shape", "bool", "complex"]),
)
def test_ugv_bad_values_raise(field, kind):
    n = UGV_VECTORS.get(field)
    good = np.ones(n) if n else np.asarray(0.5)
    value = {
        "nan": np.where(np.arange(good.size) == 0, NAN, good).reshape(good.shape),
        "inf": np.full(good.shape, -INF),
        "shape": np.ones((n or 1) + 1),
        "bool": np.ones(good.shape, bool),
        "complex": good + 1j,
    }[kind]
    error = TypeError if kind in ("bool", "complex") else ValueError
    _raises(field, qj.ugv, PARAMS, error=error, **{field: value})


@FEW
@given(st.sampled_from(["speed", "deck_height", "platform_half_size", "rotor_gain"]))
def test_ugv_negative_values_raise(field):
    n = UGV_VECTORS.get(field)
    value = -0.1 if n is None else np.where(np.arange(n) == n - 1, -0.1, 0.5)
    _raises(field, qj.ugv, PARAMS, error=ValueError, **{field: value})


def test_ugv_switches_and_degenerate_heading():
    _raises("heading", qj.ugv, PARAMS, heading=(0.0, 0.0), error=ValueError)
    for bad in (1, "yes", None):
        _raises("ground_effect", qj.ugv, PARAMS, ground_effect=bad, error=TypeError)
    _raises("params", qj.ugv, None, error=TypeError)


def test_environment_container_rules():
    env = qj.ugv(PARAMS)
    fields = {f.name: getattr(env, f.name) for f in _fields(env)}
    cases = [
        ("ugv_velocity", jnp.asarray([0.5, 0.0, 0.1]), ValueError),  # vertical motion
        ("ugv_position0", jnp.asarray([0.0, 0.0, -0.1]), ValueError),  # deck below ground
        ("ground_effect_gain", jnp.asarray(1.5), ValueError),
        ("ground_effect_gain", jnp.asarray(-0.1), ValueError),
        ("rotor_gain", jnp.asarray([1.0, -1.0, 1.0, 1.0]), ValueError),
        ("platform_half_size", jnp.asarray([0.5, -0.5]), ValueError),
        ("platform_half_size", jnp.asarray([0.5, 0.5, 0.5]), ValueError),
        ("rotor_gain", jnp.ones(4, jnp.int32), TypeError),
        ("ugv_velocity", jnp.asarray([NAN, 0.0, 0.0]), ValueError),
    ]
    for field, value, error in cases:
        _raises(field, qj.Environment, error=error, **{**fields, field: value})


# -------------------------------------------------------------------------------------------------
# scenario() overrides
LANDINGS = [n for n in qj.SCENARIOS if n != "hover"]

OVERRIDES = dict(
    ts=_finite(0.005, 0.05),
    speed=_finite(0.0, 2.0),
    deck_height=_finite(0.0, 1.0),
    landing_height=_finite(0.0, 0.5),
    crash_speed=_finite(0.1, 2.0),
    r=st.one_of(_finite(0.0, 1e4), st.lists(_finite(0.0, 1e4), min_size=4, max_size=4)),
    terminal_scale=_finite(0.0, 10.0),
    l1_a=_finite(0.1, 10.0),
    l1_cutoff=_finite(1.0, 100.0),
    start_offset=st.lists(_finite(-1.0, 1.0), min_size=3, max_size=3),
    mass_factor=_finite(0.5, 2.0),
    rotor4=_finite(0.0, 1.0),
    ge=st.booleans(),
    l1=st.booleans(),
    rho=_finite(0.0, 10.0),
    model_drag=_finite(0.0, 1e-3),
    plant_inertia=st.lists(_finite(1e-5, 1e-4), min_size=3, max_size=3),
    q_far=st.lists(_finite(0.0, 1e3), min_size=13, max_size=13),
)


@FEW
@given(st.sampled_from(LANDINGS), st.fixed_dictionaries({}, optional=OVERRIDES))
def test_valid_scenario_overrides_round_trip(name, kw):
    sc = qj.scenario(name, **kw)
    where = dict(
        ts=sc.ts,
        speed=sc.env.ugv_velocity[0],
        deck_height=sc.env.ugv_position0[2],
        landing_height=sc.landing_height,
        crash_speed=sc.crash_speed,
        r=sc.nmpc.r,
        terminal_scale=sc.nmpc.terminal_scale,
        l1_a=sc.l1.a,
        l1_cutoff=sc.l1.cutoff,
        start_offset=sc.x0[:3] - jnp.asarray([2.0, 0.0, 5.0]),
        mass_factor=sc.plant.mass / sc.model.mass,
        rotor4=sc.env.rotor_gain[3],
        ge=sc.env.ground_effect_gain,
        l1=sc.l1.gain,
        rho=sc.plant.rho,
        model_drag=sc.model.drag,
        plant_inertia=sc.plant.inertia,
        q_far=sc.nmpc.q_far,
    )
    for key, value in kw.items():
        expected = np.broadcast_to(np.asarray(value, float), np.shape(where[key]))
        np.testing.assert_allclose(where[key], expected, rtol=1e-14, atol=1e-15, err_msg=key)
    if "rho" in kw:
        np.testing.assert_array_equal(sc.model.rho, kw["rho"])


SCENARIO_NUMBERS = {
    "ts": (0.01, [0.0, -0.01]),
    "speed": (0.5, [-0.1]),
    "deck_height": (0.25, [-0.1]),
    "platform_half_size": ((0.5, 0.5), [(0.5, -0.1)]),
    "landing_height": (0.05, [-0.01]),
    "crash_speed": (0.5, [0.0, -1.0]),
    "r": (1000.0, [-1.0, (1.0, 1.0, -1.0, 1.0)]),
    "terminal_scale": (1.0, [-0.5]),
    "l1_a": (1.0, [0.0, -1.0]),
    "l1_cutoff": (15.0, [0.0, -1.0]),
    "start_offset": ((0.0, 0.0, 0.0), []),
    "mass_factor": (1.0, [0.0, -2.0]),
    "rotor4": (1.0, [-0.5]),
    "q_far": (np.ones(13), [np.where(np.arange(13) == 4, -1.0, 1.0)]),
    "q_close": (np.ones(13), [np.where(np.arange(13) == 0, -1.0, 1.0)]),
}


@FEW
@given(
    st.sampled_from(sorted(SCENARIO_NUMBERS)),
    st.sampled_from(["nan", "inf", "range", "shape", "bool", "complex"]),
    st.sampled_from(list(qj.SCENARIOS)),
)
def test_scenario_bad_overrides_raise(field, kind, name):
    """Every override is checked, also in the scenarios that do not use it (``speed`` of hover)."""
    good, out_of_range = SCENARIO_NUMBERS[field]
    good = np.asarray(good, float)
    if kind == "range":
        if not out_of_range:
            return
        value = out_of_range[0]
    else:
        value = {
            "nan": np.full(good.shape, NAN),
            "inf": np.full(good.shape, INF),
            "shape": np.ones(good.shape + (2,)),
            "bool": np.ones(good.shape, bool),
            "complex": good + 1j,
        }[kind]
    error = TypeError if kind in ("bool", "complex") else ValueError
    _raises(field, qj.scenario, name, error=error, **{field: value})


def test_scenario_switches_choices_and_pairs():
    _raises("ge", qj.scenario, "landing_nmpc", ge="yes", error=TypeError)
    _raises("l1", qj.scenario, "landing_nmpc", l1=2, error=TypeError)
    _raises("u_ref", qj.scenario, "landing_nmpc", u_ref="idle", error=ValueError)
    _raises("u_ref", qj.scenario, "landing_nmpc", u_ref=(0.1, NAN, 0.1, 0.1), error=ValueError)
    _raises("u_ref", qj.scenario, "landing_nmpc", u_ref=(0.1, 0.1), error=ValueError)
    # a pair: the L1's rate too fast for the sample time
    err = _raises("l1_a", qj.scenario, "landing_l1_ge", l1_a=100.0, ts=0.02, error=ValueError)
    assert "ts = 0.02" in str(err.value)
    qj.scenario("landing_l1_ge", l1_a=100.0, ts=0.01)  # a ts = 1.0 < 1.59
    qj.scenario("landing_nmpc", ge=1, l1=0)  # switches read from a config file


@FEW
@given(
    st.sampled_from(["", "model_", "plant_"]),
    st.sampled_from(
        [
            ("mass", -0.01),
            ("rho", 12.0),
            ("inertia", (1e-5, 1e-5)),
            ("drag", NAN),
            ("motor_spin_down_ratio", 0.0),
            ("rotor_speed_max", 100.0),
            ("rotor_speed_step", -1.0),
        ]
    ),
)
def test_scenario_vehicle_overrides_raise(prefix, case):
    field, value = case
    err = _raises(field, qj.scenario, "landing_nmpc", error=ValueError, **{prefix + field: value})
    assert f"QuadParams.{field}" in str(err.value)


def test_float32_smoke(float32):
    """With x64 off the builders make float32 leaves, and still validate."""
    p = qj.crazyflie(mass=0.03, gravity=10)
    env = qj.ugv(p, speed=1)
    l1p = qj.l1_params(a=2)
    for leaf in jax.tree.leaves((p, env, l1p)):
        assert leaf.dtype == jnp.float32
    _raises("mass", qj.crazyflie, mass=NAN, error=ValueError)
    _raises("speed", qj.ugv, p, speed=-1.0, error=ValueError)
    _raises("a", qj.l1_params, a=0.0, error=ValueError)


# -------------------------------------------------------------------------------------------------
# entry points of the solver and closed-loop modules, through their public API
N = 5
X0 = qj.hover_state((0.0, 0.0, 1.0))
XREF = jnp.tile(X0, (N + 1, 1))
WEIGHTS = dict(q=jnp.ones(13), r=jnp.ones(4), q_terminal=jnp.ones(13))


def _ocp_case(field, **changes):
    args = dict(x0=X0, xref=XREF, weights=dict(WEIGHTS), ts=0.01)
    for k, x in changes.items():
        if k in WEIGHTS:
            args["weights"][k] = x
        else:
            args[k] = x
    return field, args


OCP_CASES = [
    _ocp_case("weights.q", q=-jnp.ones(13)),
    _ocp_case("weights.r", r=jnp.asarray([1.0, -1.0, 1.0, 1.0])),
    _ocp_case("weights.q_terminal", q_terminal=jnp.full(13, NAN)),
    _ocp_case("ts", ts=0.0),
    _ocp_case("ts", ts=-0.01),
    _ocp_case("ts", ts=NAN),
]
OCP_SHAPE_CASES = [
    _ocp_case("x0", x0=X0[:12]),
    _ocp_case("x0", x0=X0.at[3].set(NAN)),
    _ocp_case("xref", xref=XREF[:-1]),
    _ocp_case("weights.q", q=jnp.ones(12)),
]


def _solve(args):
    """``solve_ocp`` on a cheap config; every case here fails validation before any tracing."""
    weights = qj.CostWeights(**args["weights"])
    config = qj.SolverConfig(horizon=N)
    return qj.solve_ocp(args["x0"], args["xref"], weights, PARAMS, args["ts"], config)


@pytest.mark.parametrize("field, args", OCP_CASES + OCP_SHAPE_CASES)
def test_solve_ocp_rejects_before_compiling(field, args):
    with pytest.raises(ValueError) as err:
        _solve(args)
    assert field.split(".")[-1] in str(err.value)


@pytest.mark.parametrize(
    "field, args",
    OCP_CASES + OCP_SHAPE_CASES,
)
def test_solve_ocp_messages_are_uniform(field, args):
    with pytest.raises(ValueError) as err:
        _solve(args)
    _assert_names(err, field.split(".")[-1])


@FEW
@given(
    st.lists(_finite(0.0, 1e3), min_size=13, max_size=13),
    st.lists(_finite(0.0, 1e3), min_size=13, max_size=13),
    st.one_of(_finite(0.0, 1e4), st.lists(_finite(0.0, 1e4), min_size=4, max_size=4)),
    st.one_of(
        st.sampled_from(["hover", "zero"]), st.lists(_finite(-1.0, 1.0), min_size=4, max_size=4)
    ),
    _finite(0.0, 10.0),
)
def test_valid_nmpc_params_round_trip(q_far, q_close, r, u_ref, terminal_scale):
    p = qj.nmpc_params(
        PARAMS, q_far=q_far, q_close=q_close, r=r, u_ref=u_ref, terminal_scale=terminal_scale
    )
    np.testing.assert_array_equal(p.q_far, q_far)
    np.testing.assert_array_equal(p.q_close, q_close)
    np.testing.assert_array_equal(p.r, np.broadcast_to(r, (4,)))
    np.testing.assert_array_equal(p.terminal_scale, terminal_scale)
    named = {"hover": np.full(4, float(qj.hover_thrust(PARAMS))), "zero": np.zeros(4)}
    np.testing.assert_array_equal(p.u_ref, named[u_ref] if isinstance(u_ref, str) else u_ref)


@pytest.mark.parametrize(
    "field, kw",
    [
        ("q_far", dict(q_far=np.where(np.arange(13) == 2, -1.0, 1.0))),
        ("q_close", dict(q_close=np.full(13, NAN))),
        ("r", dict(r=-1.0)),
        ("terminal_scale", dict(terminal_scale=INF)),
        pytest.param("u_ref", dict(u_ref="idle")),
        pytest.param("q_far", dict(q_far=np.ones(12))),
        pytest.param("u_ref", dict(u_ref=(0.1, NAN, 0.1, 0.1))),
        pytest.param("u_ref", dict(u_ref=(0.1, 0.1))),
        pytest.param(
            "r",
            dict(r=(1.0, 1.0, 1.0)),
        ),
        pytest.param(
            "q_far",
            dict(q_far=np.ones(13, bool)),
        ),
    ],
)
def test_nmpc_params_bad_values_raise(field, kw):
    _raises(field, qj.nmpc_params, PARAMS, **kw)


SIM_INTS = ("steps", "horizon", "l1_substeps", "plant_substeps", "rti_iters", "init_iters")


@FEW
@given(
    st.fixed_dictionaries(
        {},
        optional={
            **{k: st.integers(1, 10_000) for k in SIM_INTS},
            "progress_every": st.integers(0, 100),
            "linearize": st.sampled_from(["auto", "stages", "sweep"]),
        },
    )
)
def test_valid_sim_config_round_trips(kw):
    cfg = qj.SimConfig(**kw)
    for k, x in kw.items():
        assert getattr(cfg, k) == x
    assert jax.tree.leaves(cfg) == []


@pytest.mark.parametrize(
    "field, value",
    [
        ("steps", 0),
        ("horizon", -1),
        ("rti_iters", 2.5),
        ("init_iters", "40"),
        pytest.param("linearize", "fast"),
        pytest.param("progress_every", -1),
        pytest.param("steps", True),
    ],
)
def test_sim_config_bad_values_raise(field, value):
    _raises(field, qj.SimConfig, **{field: value})


@functools.cache
def _scenario_fields():
    sc = qj.scenario("landing_l1_ge")
    return {f.name: getattr(sc, f.name) for f in dataclasses.fields(sc)}


@FEW
@given(ts=_finite(1e-4, 1.0), crash_speed=_finite(1e-3, 10.0))
def test_valid_scenario_container_round_trips(ts, crash_speed):
    fields = {**_scenario_fields(), "ts": jnp.asarray(ts), "crash_speed": jnp.asarray(crash_speed)}
    sc = qj.Scenario(**fields)
    assert float(sc.ts) == ts and float(sc.crash_speed) == crash_speed


@pytest.mark.parametrize(
    "field, value",
    [
        ("ts", 0.0),
        ("ts", -0.01),
        ("ts", NAN),
        ("crash_speed", 0.0),
        pytest.param("ts", INF),
        pytest.param("x0", jnp.zeros(12)),
        pytest.param(
            "landing_height",
            -0.1,
        ),
    ],
)
def test_scenario_container_bad_values_raise(field, value):
    fields = {**_scenario_fields(), field: jnp.asarray(value)}
    _raises(field, qj.Scenario, error=ValueError, **fields)
