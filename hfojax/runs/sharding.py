"""Run over several devices with JAX's own sharding (a `Mesh` and `NamedSharding`).

Two axes can be split across the devices of a one-dimensional mesh:
- the seeds axis (every leaf of a vmapped `TrainingState`): seeds are independent,
  so each device trains its own seeds and nothing is communicated;
- with a single seed, the parallel-environment axis: the environments, their
  observations and the staging area are split, the learner (networks,
  optimisers, replay) is replicated, and XLA inserts the collectives that
  gather the new transitions into the replay and keep the replicas equal.

Multi-host: call `jax.distributed.initialize()` (coordinator address, number of
processes, process id; see the JAX documentation) at the start of each process
before building the `Run`; `jax.devices()` then lists every host's devices and
the same mesh spans them all.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from hfojax.errors import InputError

AXIS = "devices"


def select_devices(devices) -> list:
    """`"all"` or a count -> the devices to use; InputError naming the flag."""
    available = jax.devices()
    if devices in (None, "all"):
        return available
    try:
        n = int(devices)
    except (TypeError, ValueError):
        raise InputError(f"--devices {devices!r}: expected 'all' or a count") from None
    if not 1 <= n <= len(available):
        raise InputError(f"--devices {n}: must be in [1, {len(available)}] "
                         f"(the available devices)")
    return available[:n]


def make_mesh(devices) -> Mesh:
    return Mesh(np.asarray(select_devices(devices)), (AXIS,))


def shard_seeds(tree, mesh: Mesh):
    """Place every leaf's leading (seeds) axis across the mesh."""
    n = mesh.devices.size
    sharded = NamedSharding(mesh, PartitionSpec(AXIS))

    def place(x):
        if x.shape[0] % n:
            raise InputError(f"{x.shape[0]} seeds do not divide over {n} devices")
        return jax.device_put(x, sharded)

    return jax.tree.map(place, tree)


def shard_envs(state, mesh: Mesh, n_envs: int):
    """One seed's TrainingState (with a leading seeds axis of 1): split the
    environment axis (axis 1) of the environments, observations and staging;
    replicate the rest."""
    n = mesh.devices.size
    if n_envs % n:
        raise InputError(f"n_envs = {n_envs} does not divide over {n} devices")
    split = NamedSharding(mesh, PartitionSpec(None, AXIS))
    replicated = NamedSharding(mesh, PartitionSpec())

    def place(x, by_env: bool):
        return jax.device_put(x, split if by_env and x.ndim >= 2 and x.shape[1] == n_envs
                              else replicated)

    env_parts = {"env_state", "obs", "staging"}
    return state.replace(**{
        name: jax.tree.map(lambda x, by=name in env_parts: place(x, by), getattr(state, name))
        for name in state.__dataclass_fields__})
