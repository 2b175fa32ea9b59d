"""Test settings: float64 and strict dtype promotion (set here, never on import)."""

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
# Rank promotion "raise" (as diffrax's tests set it): every implicit broadcast between
# arrays of different ranks is an error; the package broadcasts explicitly.
jax.config.update("jax_numpy_rank_promotion", "raise")

import os

# In-process CLI calls (tests/test_cli.py) must not write to the user's compile cache;
# tests/test_compile_cache.py turns it on explicitly in its subprocesses.
os.environ.setdefault("IGTRACK_NO_COMPILE_CACHE", "1")
# ... and nothing in this process uses JAX's persistent cache at all.
jax.config.update("jax_enable_compilation_cache", False)

import pytest


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop every compiled program after each test module: the suite compiles
    hundreds of programs, and keeping all of them alive (JAX's caches and the
    engine's) exhausts the process's memory mappings on a 2-core CI machine."""
    yield
    from igtrack_jax import engine

    engine.clear_cache()
    jax.clear_caches()
