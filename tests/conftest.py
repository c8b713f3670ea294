"""Tests run in float64 (float32 is checked explicitly where it matters)."""

import jax

jax.config.update("jax_enable_x64", True)
