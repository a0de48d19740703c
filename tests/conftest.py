"""Test configuration: float64 JAX for every test (hydrolift enables it on import too)."""

import jax

jax.config.update("jax_enable_x64", True)
