"""Shared test settings: an on-disk XLA compilation cache for the session, so identical programs
built by different tests (same shapes, same configuration) compile once."""

import os
import tempfile

import jax

_CACHE = os.environ.get("DMLAC_TEST_JAX_CACHE") or os.path.join(tempfile.gettempdir(), "dmlac-jax-test-xla-cache")
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
