"""The closed loop's controller variants as objects (quadjax.loop_controllers).

Oracles: the variant each scenario structure names (the scenario's own flags), the offset-free
force's first-order low-pass in closed form, and the delay-aware L1's predictor step equal to
the thesis' step given the command of the measurement's time (an independent path through
``l1_predict``). The loop's numbers under the objects are the chapter-5 comparison's and the
existing delay, offset-free and cooperative tests'.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadjax as qj
from quadjax.l1 import l1_init, l1_predict
from quadjax.loop_controllers import (
    Cooperative,
    DelayAware,
    DelayLine,
    LeaderFollower,
    Measured,
    Nominal,
    OffsetFree,
    loop_controller,
)
from quadjax.nmpc import NMPCState

DELAYED = qj.SimConfig(max_delay=3)


@pytest.mark.parametrize("kw, config, expected", [
    (dict(), qj.SimConfig(), LeaderFollower(Measured(), Nominal())),
    (dict(measurement_delay=2), DELAYED, LeaderFollower(Measured(), Nominal())),
    (dict(measurement_delay=2, delay_aware=True), DELAYED,
     LeaderFollower(DelayAware(), Nominal())),
    # a delay-aware controller with no delay line is the thesis' (nothing to predict over)
    (dict(delay_aware=True), qj.SimConfig(), LeaderFollower(Measured(), Nominal())),
    (dict(offset_free=True), qj.SimConfig(), LeaderFollower(Measured(), OffsetFree())),
    (dict(measurement_delay=2, delay_aware=True, offset_free=True), DELAYED,
     LeaderFollower(DelayAware(), OffsetFree())),
    (dict(cooperative=True), qj.SimConfig(), Cooperative(Measured(), Nominal())),
])
def test_the_variant_is_the_scenarios_structure(kw, config, expected):
    law = loop_controller(qj.scenario("landing_nmpc", **kw), config)
    assert law == expected and type(law) is type(expected)
    assert jax.tree.leaves(law) == []  # no arrays: the objects are a program's structure
    hash(law)


def _l1(sigma_um, x):
    return eqx.tree_at(lambda s: s.sigma_um, l1_init(x), jnp.asarray(sigma_um, jnp.float64))


def test_offset_free_force_is_a_first_order_low_pass():
    sc = qj.scenario("wind_l1_ge", offset_free=True)
    yaw = np.pi / 2  # body x along world y
    x = qj.hover_state((0.0, 0.0, 1.0)).at[3:7].set(
        jnp.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]))
    sigma = np.array([0.02, -0.01])
    l1s = _l1(sigma, x)
    nm = OffsetFree().init(sc, NMPCState(jnp.zeros((2, 4)), jnp.zeros(3), jnp.zeros(0)))
    np.testing.assert_array_equal(np.asarray(nm.disturbance), np.zeros(3))
    decay = float(np.exp(-float(sc.l1.cutoff) * float(sc.ts)))
    for n in range(1, 6):
        nm = OffsetFree().observe(sc, nm, l1s, x)
        expected = (1.0 - decay ** n) * np.array([-sigma[1], sigma[0], 0.0])  # R(yaw) [s, 0]
        np.testing.assert_allclose(np.asarray(nm.disturbance), expected, rtol=1e-12, atol=1e-15)
    # a non-finite estimate leaves the force as it was
    held = OffsetFree().observe(sc, nm, _l1([np.nan, 0.0], x), x)
    np.testing.assert_array_equal(np.asarray(held.disturbance), np.asarray(nm.disturbance))
    # the thesis' prediction ignores the L1
    assert Nominal().observe(sc, nm, l1s, x) is nm


def test_delay_aware_l1_steps_with_the_command_of_the_measurements_time():
    config = DELAYED
    sc = qj.scenario("landing_l1_ge", measurement_delay=2, delay_aware=True)
    ring, i, lag = 3, 7, 2
    x = qj.hover_state((0.0, 0.0, 1.0)).at[7:10].set(jnp.array([0.2, -0.1, 0.3]))
    l1s = l1_init(x)
    rng = np.random.default_rng(0)
    applied, commands = (jnp.asarray(rng.uniform(0.05, 0.1, (ring, 4))) for _ in range(2))
    buf = DelayLine(jnp.zeros((ring, 13)), applied, commands)
    u_sat, u_mpc = jnp.full(4, 0.08), jnp.full(4, 0.075)
    got, buf2 = DelayAware().update(sc, config, l1s, x, u_sat, u_mpc, buf, i)
    u_then = applied[(i - lag) % ring]
    want = l1_predict(l1s, x, u_then, sc.model, sc.l1, sc.ts)
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(np.asarray(buf2.applied[i % ring]), np.asarray(u_sat))
    np.testing.assert_array_equal(np.asarray(buf2.commands[i % ring]), np.asarray(u_mpc))
    # the thesis' controller steps with the command just sent and keeps no memory
    got, same = Measured().update(sc, config, l1s, x, u_sat, u_mpc, buf, i)
    want = l1_predict(l1s, x, u_sat, sc.model, sc.l1, sc.ts)
    np.testing.assert_array_equal(np.asarray(got.z_hat), np.asarray(want.z_hat))
    assert same is buf
