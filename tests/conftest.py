import os
import shutil
import tempfile

# Tests run on CPU JAX; several fake devices let the sharding tests run anywhere. The
# tests' programs are tiny and run briefly, so compiling them is most of their time: LLVM's
# optimisation level 0 compiles the tiny training program 1.9 times faster (22.3 s against
# 41.6 s on a 2-core AMD EPYC; benchmarks/RESULTS.md, "The test run"). It rounds a little
# differently, so a test compares runs made under the same flags, as every test here does.
# A flag already in the user's XLA_FLAGS keeps the user's value; the others are added.
os.environ.setdefault("JAX_PLATFORMS", "cpu")
_xla_flags = os.environ.get("XLA_FLAGS", "").split()
for _flag in ("--xla_force_host_platform_device_count=4", "--xla_backend_optimization_level=0"):
    if not any(f.split("=")[0] == _flag.split("=")[0] for f in _xla_flags):
        _xla_flags.append(_flag)
os.environ["XLA_FLAGS"] = " ".join(_xla_flags)

# Many tests compile the same tiny training programs, in pytest-xdist's workers and in
# the subprocesses some of them start (`hfojax train`, `reproduce --jobs`). One persistent
# compilation cache for the whole test session, set in the environment before the workers
# start (they and the subprocesses inherit it; JAX reads it when imported), compiles each
# program once. `HFOJAX_TEST_CACHE=DIR` keeps it in DIR, across sessions.
_OWN_CACHE = "JAX_COMPILATION_CACHE_DIR" not in os.environ and "HFOJAX_TEST_CACHE" not in os.environ
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.environ.get("HFOJAX_TEST_CACHE")
                      or tempfile.mkdtemp(prefix="hfojax-xla-"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")


def pytest_unconfigure(config):
    """The session's own cache goes when the session ends (in the controller, not a worker)."""
    if _OWN_CACHE and not hasattr(config, "workerinput"):
        shutil.rmtree(os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)
