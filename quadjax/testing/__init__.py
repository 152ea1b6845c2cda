"""Independent reference implementations for tests and benchmarks.

Nothing here is part of the solver: each module re-implements a piece of the problem by another
code path (``ipopt``: the NMPC OCP in CasADi + IPOPT) so that ``quadjax`` can be checked against
something it did not compute itself: a test compares with an analytic result, an invariant, finite differences or an independent implementation. Optional dependencies are imported lazily, so
``import quadjax.testing.ipopt`` works without them; install them with
``pip install -e ".[verify]"``.
"""
