"""The errors hfojax reports as one line and exit code 2 (`REFUSALS`), not a traceback.

Each names what was wrong and what is allowed. They are raised at the boundary
(a config, a flag, a public function's argument, a run directory), before any
compiled program runs. Any other exception is a bug and keeps its traceback.
"""

from __future__ import annotations

import contextlib
import numbers
from typing import Any


class InputError(ValueError):
    """Bad input: a config field, an environment parameter, a flag or an argument,
    named with its allowed range. A ValueError, so `except ValueError` still holds."""


class RunError(Exception):
    """A run directory problem: missing, corrupt, another version's, or busy."""


# What the CLI and reproduce's workers report as one line and exit code 2.
REFUSALS = (RunError, InputError, OSError)

INT32_MAX = 2**31 - 1  # the largest count an int32 holds (the compiled programs' counters)
# What XLA raises when a compiled program fails (out of memory, a device error); named, so
# that this module imports no JAX.
XLA_ERRORS = ("XlaRuntimeError", "JaxRuntimeError")


@contextlib.contextmanager
def device_errors(fields: str):
    """An error XLA raises (out of memory, a device error; numpy's MemoryError too) as a
    RunError of one line: its first line, and `fields`, the config fields likely to blame."""
    try:
        yield
    except Exception as exc:
        if type(exc).__name__ not in XLA_ERRORS and not isinstance(exc, MemoryError):
            raise
        first = next((line for line in str(exc).splitlines() if line.strip()), "")
        raise RunError(f"XLA failed: {type(exc).__name__}: {first.strip()[:300]} (the fields "
                       f"likely to blame: {fields})") from None


def require_int(name: str, value: Any, minimum: int, maximum: int | None = None) -> int:
    """`value` as an int if it is an integer (numpy's too, not a bool) >= `minimum` (and
    <= `maximum`); else an InputError that names `name` and the range."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or \
            value < minimum or (maximum is not None and value > maximum):
        allowed = f">= {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"
        raise InputError(f"{name} = {value!r}: must be an integer {allowed}")
    return int(value)
