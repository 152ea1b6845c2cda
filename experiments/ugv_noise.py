"""The cooperative landing when the UGV reports its state with noise (``ugv_noise_std``).

    python experiments/ugv_noise.py

The 0.5 m/s cooperative landing (ground effect, L1, N = 100, 10 s) with the UGV's report exact,
with std [2 cm, 2 cm, 0.01 rad, 0.05 m/s] and with [5 cm, 5 cm, 0.02 rad, 0.1 m/s]: settling
time, steady and final errors, tilt and the UGV's effort (integral of a^2 + r^2).
"""

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax.scenarios import stack  # noqa: E402

cfg = qj.SimConfig(steps=1000, horizon=100)
lanes = [qj.scenario("landing_l1_ge", cooperative=True, ugv_noise_std=s) for s in ((0, 0, 0, 0), (0.02, 0.02, 0.01, 0.05), (0.05, 0.05, 0.02, 0.1))]
tr = qj.simulate_batch(stack(lanes), cfg)
ms = jax.vmap(lambda t: qj.run_metrics(t, 0.01))(tr)
for i in range(3):
    print(i, {k: float(np.asarray(ms[k])[i]) for k in ("settling_time_s", "steady_altitude_error_m", "final_position_error_m", "max_tilt_deg")},
          "UGV effort", float(np.sum(np.asarray(tr.u_ugv)[i]**2) * 0.01))
