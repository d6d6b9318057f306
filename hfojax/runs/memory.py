"""A run's memory: its estimate (`memory_parts`), what the machine has for it
(`available_memory`: /proc, a cgroup, the address-space limit, an accelerator) and the
refusal of a run that cannot fit (`require_memory`), before anything is allocated."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import resource

import jax

from hfojax.errors import RunError
from hfojax.learner.config import Config

# What a training process needs beyond its training state, and per byte of that state,
# from one chunk's peak (/proc: VmHWM resident, VmPeak address space), fresh and resumed,
# on a 2-core CPU: the tiny test config (1.3 MB of state) peaks at 0.97 GB resident and
# 2.16 GB of address space, and with a replay of 1,000,000 (524 MB of state) at 1.57 and
# 2.79 GB (resumed: the file's bytes and the arrays read from them, then the state).
# A GPU holds the state once, and XLA's buffers beside it (not measured here).
PROCESS_BYTES = {"memory": 1.0e9, "address space": 2.2e9, "device memory": 0.5e9}
STATE_FACTOR = {"memory": 1.3, "address space": 1.5, "device memory": 1.3}
# The parts of the training state (`TrainingState`'s fields; the others: "environments") and
# the Config fields that size them; "chunk metrics" are a chunk's outputs, "working" XLA's
# buffers that grow with the sizes (`memory_parts`).
STATE_PARTS = {"replay": "replay", "staging": "staging", "exploiter": "networks",
               "explorer": "networks", "predictor": "networks"}
PART_FIELDS = {"replay": "replay_capacity", "staging": "n_envs, frames_per_trial",
               "networks": "hidden, predictor_hidden", "environments": "n_envs",
               "chunk metrics": "chunk_iters, n_envs",
               "working": "hidden, predictor_hidden, n_envs, batch_size, positive_tries"}
OUTSIDE_STATE = ("chunk metrics", "working")
# Where XLA fails anyway (out of memory, a device error), the fields likely to blame.
SIZE_FIELDS = "replay_capacity, n_envs, hidden, predictor_hidden, batch_size, chunk_iters, seeds"


def memory_parts(shapes, config: Config, seeds: int) -> dict[str, int]:
    """Bytes of each part of the training state (`STATE_PARTS`, all seeds, from its
    ShapeDtypeStructs `shapes`), of a chunk's metrics (on the device and on the host) and of
    XLA's working buffers at the least (the activations of acting and of an update's batch,
    positive_fraction's draws)."""
    c = config
    parts = dict.fromkeys(PART_FIELDS, 0)
    for field in dataclasses.fields(shapes):
        parts[STATE_PARTS.get(field.name, "environments")] += sum(
            math.prod(s.shape) * s.dtype.itemsize
            for s in jax.tree.leaves(getattr(shapes, field.name)))
    # per iteration and seed: each environment's outcome, return and length (7 bytes)
    # and about 20 scalars
    parts["chunk metrics"] = 2 * seeds * c.chunk_iters * (7 * c.n_envs + 128)
    widths = sum(c.hidden) + sum(c.predictor_hidden)
    parts["working"] = seeds * (4 * widths * (4 * c.n_envs + 12 * c.batch_size)
                                + 5 * c.positive_batch * c.positive_tries)
    return parts


def require_memory(parts: dict[str, int], config: Config, seeds: int, devices: int) -> None:
    """RunError where a run of `parts` (`memory_parts`) over `devices` devices cannot fit in
    this machine's memory (`available_memory`): the estimate (`PROCESS_BYTES`, and
    `STATE_FACTOR` times the state), its largest parts and their fields."""
    outside = sum(parts[k] for k in OUTSIDE_STATE)
    state = sum(parts.values()) - outside
    for kind, limit, source in available_memory():
        share = 1 / devices if kind == "device memory" else 1
        need = PROCESS_BYTES[kind] + share * (STATE_FACTOR[kind] * state + outside)
        if need > limit:
            raise RunError(
                f"this run needs about {_bytes(need)} of {kind}, more than the "
                f"{_bytes(limit)} {source}: {_largest(parts)}, for {seeds} seed(s) x "
                f"{config.n_envs} environments; make those fields or --seeds smaller")


def available_memory() -> list[tuple[str, float, str]]:
    """(kind, bytes, where from) of the memory a run may use: the machine's available
    memory (/proc/meminfo's MemAvailable, a cgroup's memory.max where lower) and what this
    process holds, the address-space limit (RLIMIT_AS, `ulimit -v`) where there is one,
    and an accelerator's memory."""
    out = []
    held = _kb_field("/proc/self/status", "VmRSS") or 0.0
    free = [(v, what) for v, what in ((_kb_field("/proc/meminfo", "MemAvailable"),
                                       "available (MemAvailable)"),
                                      (_cgroup_free(), "its cgroup allows")) if v is not None]
    if free:
        value, what = min(free)
        out.append(("memory", value + held, what))
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft != resource.RLIM_INFINITY:
        out.append(("address space", soft, "the address-space limit allows (ulimit -v)"))
    device = jax.local_devices()[0]
    if device.platform != "cpu":
        limit = (device.memory_stats() or {}).get("bytes_limit")
        if limit:
            out.append(("device memory", limit, f"{device.device_kind} has"))
    return out


def _kb_field(path: str, field: str) -> float | None:
    """A `Field:  N kB` line's bytes of a /proc file (meminfo, self/status); None without."""
    with contextlib.suppress(OSError, ValueError, StopIteration):
        with open(path) as f:
            return 1024.0 * int(next(line for line in f if line.startswith(field + ":")).split()[1])
    return None


def _cgroup_free() -> float | None:
    """What a cgroup (v2) memory limit leaves: memory.max less memory.current; None without."""
    with contextlib.suppress(OSError, ValueError):
        with open("/sys/fs/cgroup/memory.max") as f, open("/sys/fs/cgroup/memory.current") as g:
            return float(int(f.read()) - int(g.read()))
    return None


def _bytes(n: float) -> str:
    """`7.5 TB`, `18.2 GB`, `512 MB`."""
    for unit, size in (("TB", 1e12), ("GB", 1e9)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{n / 1e6:.0f} MB"


def _largest(parts: dict[str, int]) -> str:
    """The parts of the estimate from a tenth of it on, largest first, with their fields."""
    total = sum(parts.values())
    big = sorted((k for k in parts if parts[k] >= total / 10), key=parts.get, reverse=True)
    return "; ".join(f"{k} {_bytes(parts[k])} ({PART_FIELDS[k]})" for k in big)
