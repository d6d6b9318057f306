"""The repository's scripts (benchmarks/, experiments/) loaded as modules for tests."""

import importlib.util
import inspect
import os
import sys

ROOT = os.path.join(os.path.dirname(__file__), "..")


def load_script(relpath: str):
    """The script at `relpath` (from the repository root) as a module, loaded once."""
    name = os.path.splitext(os.path.basename(relpath))[0]
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, os.path.join(ROOT, relpath))
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module  # dataclasses look their module up
        spec.loader.exec_module(module)
    return sys.modules[name]


def two_arg(policy):
    """`policy(key, obs)` from an experiment's (key, obs) or (policy_params, key, obs) policy."""
    if len(inspect.signature(policy).parameters) == 3:
        return lambda key, obs: policy(None, key, obs)
    return policy
