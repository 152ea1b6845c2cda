"""The wake model where a fleet flies: the crossing pair of tests/test_fleet.py with the plant's
downwash on (gain 1) and off, prioritised and uncoordinated (docs/fleet.md, "Downwash"), and
how many steps each vehicle's solve ended with its constraint rows unmet.

    python experiments/wake_crossing.py
"""

from __future__ import annotations

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax.fleets import AIR_DENSITY, wake_velocity  # noqa: E402

CROSSING = dict(pads=[[0.0, -0.25], [0.0, 0.25]],
                start_offsets=[[0.0, 0.6, 0.0], [0.0, -0.6, 0.0]], slot_gap=0.0,
                collision_distance=0.15)
CFG = qj.SimConfig(steps=600, horizon=40, init_iters=20)
PARAMS = qj.crazyflie()
AREA = 4 * np.pi * float(np.mean(PARAMS.rotor_radius)) ** 2


def push(x):
    """The wake's push (N) on each of the pair from the other, (2, K + 1)."""
    out = np.zeros(x.shape[:2])
    for i, j in ((0, 1), (1, 0)):
        d = x[j, :, :3] - x[i, :, :3]
        u = np.asarray(wake_velocity(PARAMS, jnp.asarray(d[:, 0] ** 2 + d[:, 1] ** 2),
                                     jnp.asarray(d[:, 2])))
        out[i] = AIR_DENSITY * AREA * u**2
    return out


def main():
    for scheme in ("priority", "none"):
        res = {}
        for gain in (0.0, 1.0):
            fl = qj.fleet("landing_l1_ge", n=2, scheme=scheme, downwash_gain=gain, **CROSSING)
            tr = qj.simulate_fleet(fl, CFG)
            m = qj.fleets.fleet_metrics(tr, fl)
            res[gain] = (np.asarray(tr.x),
                         [qj.STATUS.names[int(s)] for s in np.asarray(tr.status)[:, -1]],
                         np.asarray(m["rows_unmet_steps"]).tolist())
        (xa, sa, ua), (xb, sb, ub) = res[0.0], res[1.0]
        d0 = np.linalg.norm(xa[0, :, :3] - xa[1, :, :3], axis=-1)
        d1 = np.linalg.norm(xb[0, :, :3] - xb[1, :, :3], axis=-1)
        print(f"{scheme}: max |x(gain 1) - x(gain 0)| = {np.abs(xb - xa).max():.3g} m; largest "
              f"wake push (gain 1) = {push(xb).max() * 1e3:.3g} mN; least distance "
              f"{d0.min():.3f} / {d1.min():.3f} m; final {sa} / {sb}; steps with the rows "
              f"unmet per vehicle {ua} / {ub} of {CFG.steps}")


if __name__ == "__main__":
    main()
