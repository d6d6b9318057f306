import os
import tempfile

# Tests run on CPU JAX; several fake devices let the sharding tests run anywhere.
os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=4")

import jax  # noqa: E402

# Many tests compile the same tiny training program from fresh closures; a
# persistent compilation cache (per test session) compiles each one once.
jax.config.update("jax_compilation_cache_dir",
                  os.environ.get("HFOJAX_TEST_CACHE", tempfile.mkdtemp(prefix="hfojax-xla-")))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
