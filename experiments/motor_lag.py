"""The chapter-5 landing with lagging rotors: NMPC and NMPC + L1 against motor time constants.

The plant's rotors follow their commands with a first-order lag ``motor_time_constant`` (s,
``QuadParams``; 0 is the thesis' instant thrust); the NMPC and the L1 do not know it:

    python experiments/motor_lag.py       # ~20 s on 2 cores after compiling

Prints the metrics of ``landing_nmpc_ge`` and ``landing_l1_ge`` (10 s, N = 100) for each constant.
"""

import time

import jax

jax.config.update("jax_enable_x64", True)

import quadjax as qj  # noqa: E402
from quadjax.metrics import to_records  # noqa: E402
from quadjax.scenarios import stack  # noqa: E402

cases = [(n, tau) for tau in (0.0, 0.02, 0.05, 0.1) for n in ("landing_nmpc_ge", "landing_l1_ge")]
b = stack([qj.scenario(n, plant_motor_time_constant=tau) for n, tau in cases])
t = time.time()
tr = qj.simulate_batch(b, qj.SimConfig())
jax.block_until_ready(tr)
el = time.time() - t
labels = [f"{n} tau={tau}" for n, tau in cases]
m = to_records(labels, tr, 0.01)
print(f"{el:.0f} s")
for l in labels:
    print(
        l,
        {
            k: m[l][k]
            for k in ("steady_altitude_error_m", "max_overshoot_m", "max_tilt_deg", "outcome")
        },
    )
