"""Strict numerics for the whole suite, as in diffrax: float64, no silent rank or dtype promotion."""

import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")

sys.path.insert(0, str(Path(__file__).parent))
