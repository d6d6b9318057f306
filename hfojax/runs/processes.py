"""One run over several processes (hosts): JAX's multi-controller runtime (`jax.distributed`).

Every process runs the same command; `join` connects them before JAX is first used,
after which `jax.devices()` lists every process's devices and one mesh spans them
(`hfojax.runs.sharding`). Process 0 alone writes the run directory (`is_writer`); what it
writes is gathered from every process (`to_host`). The processes agree after each chunk
on whether any was asked to stop (`any_process`), so all stop at the same checkpoint.

A process that dies stops sending heartbeats, and JAX's coordination service then ends
the others (a fatal error, without Python's cleanup) `HEARTBEAT_S` seconds later; files
are replaced by rename only once verified (`hfojax.runs.checksums`), so what was
checkpointed survives, and `hfojax train --resume` goes on from it on any number of
processes.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.experimental import multihost_utils

from hfojax.errors import InputError, RunError, require_int

# Seconds without heartbeats after which JAX's coordination service declares a process
# dead and ends the others (jax.distributed.initialize's heartbeat_timeout_seconds; its
# default of 100 s left a survivor running for 105 s here, 30 s for about 35 s).
HEARTBEAT_S = 30
# Seconds a process waits for the others to join (jax.distributed.initialize's
# initialization_timeout).
JOIN_TIMEOUT_S = 300


def join(coordinator: str, num_processes: int | None = None,
         process_id: int | None = None) -> None:
    """Connect this process to the others of the run: `coordinator` "HOST:PORT" (process 0
    listens there), with `num_processes` and this one's `process_id`; or "auto", JAX's own
    detection of the cluster (SLURM, Open MPI, ...), where both may be left out. Before JAX
    is first used; an InputError naming the flag for bad values, a RunError where the
    processes cannot connect."""
    kwargs = {}
    if coordinator != "auto":
        host, _, port = coordinator.rpartition(":")
        if not host or not port.isdigit() or not 1 <= int(port) <= 65535:
            raise InputError(f"--coordinator {coordinator!r}: expected HOST:PORT (a port in "
                             f"[1, 65535]) or 'auto'")
        if num_processes is None or process_id is None:
            raise InputError(f"--coordinator {coordinator}: needs --num-processes and "
                             f"--process-id (or --coordinator auto)")
        kwargs["coordinator_address"] = coordinator
    if num_processes is not None:
        kwargs["num_processes"] = require_int("--num-processes", num_processes, 1)
    if process_id is not None:
        top = None if num_processes is None else num_processes - 1
        kwargs["process_id"] = require_int("--process-id", process_id, 0, top)
    try:
        jax.distributed.initialize(**kwargs, heartbeat_timeout_seconds=HEARTBEAT_S,
                                   initialization_timeout=JOIN_TIMEOUT_S)
    except (RuntimeError, ValueError) as exc:  # XLA's errors are RuntimeErrors
        first = next((line for line in str(exc).splitlines() if line.strip()), "")
        raise RunError(f"--coordinator {coordinator}: the processes did not join "
                       f"({type(exc).__name__}: {first.strip()[:200]})") from None


def count() -> int:
    return jax.process_count()


def is_writer() -> bool:
    """Whether this process writes the run directory and prints: process 0."""
    return jax.process_index() == 0


def to_host(tree):
    """Every leaf of `tree` as a NumPy array holding its whole value: an array that spans
    other processes' devices is gathered from them (every process must call this)."""
    def one(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            return multihost_utils.process_allgather(x, tiled=True)
        return np.asarray(jax.device_get(x))

    return jax.tree.map(one, tree)


def any_process(flag: bool) -> bool:
    """Whether `flag` holds in any process (every process must call this)."""
    if count() == 1:
        return flag
    return bool(np.any(multihost_utils.process_allgather(np.int32(flag))))


def require_same(value: int, what: str) -> None:
    """RunError unless every process holds the same `value` (what: its name)."""
    if count() == 1:
        return
    values = np.asarray(multihost_utils.process_allgather(np.int64(value))).reshape(-1)
    if np.any(values != values[0]):
        raise RunError(f"the processes hold different {what} ({values.tolist()}): do they "
                       f"read the same run directory?")
