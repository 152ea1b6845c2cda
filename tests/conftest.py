"""Test configuration: float64 and strict rank promotion everywhere (STYLE.md, "Tests are oracles").

The two ``jax.config`` updates run at import, before any test module imports ``quadjax``, so every
array the suite creates is float64 unless a test opts out with the ``float32`` fixture.
"""

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")

import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

settings.register_profile(
    "quadjax",
    deadline=None,
    max_examples=30,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("quadjax")


@pytest.fixture
def float32():
    """Run a test with ``jax_enable_x64`` off (float32 defaults); restore the old value after."""
    previous = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", False)
    try:
        yield
    finally:
        jax.config.update("jax_enable_x64", previous)
