"""The suite's canonical closed-loop sizes, shared so that tests whose claim does not depend on the
exact size compile one program (most of the suite's time is XLA compiling; a program compiled in
one module is loaded from the persistent compilation cache by the next, see ``conftest.py``).

Each distinct ``SimConfig`` (steps, horizon, init_iters, substeps, max_delay) and each scenario
structure (a model class, a delay buffer, the cooperative UGV) is its own compiled program, for a
single run (``simulate``) and for each batch size (``simulate_batch``).
"""

from quadjax.closed_loop import SimConfig

#: 0.6 s from Table 5.3's start at N = 20: the loop of tests/test_closed_loop.py and of the fault
#: batches (batches of 3 lanes), the cooperative loop's leader-follower run, the landing notebook.
LOOP = SimConfig(steps=60, horizon=20, init_iters=20)

#: 0.3 s at N = 6: the smallest loop, for tests that only need the plant or the model to reach the
#: compiled loop (tests/test_model.py, tests/test_plant.py, tests/test_sweeps.py, whose sweep has
#: this point: ts = 0.02, horizon 6, 0.6 s).
TINY = SimConfig(steps=30, horizon=6, init_iters=5)
