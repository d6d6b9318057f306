"""Run over several devices with JAX's own sharding (a `Mesh` and `NamedSharding`).

Two axes can be split across the devices of a one-dimensional mesh:
- the seeds axis (every leaf of a vmapped `TrainingState`): seeds are independent,
  so each device trains its own seeds and nothing is communicated; seeds that do not
  divide over the devices are padded to a multiple with copies of the last one, whose
  results are dropped (`Placement`);
- with a single seed, the parallel-environment axis: the environments, their
  observations and the staging area are split, the learner (networks,
  optimisers, replay) is replicated, and XLA inserts the collectives that
  gather the new transitions into the replay and keep the replicas equal.

Over several processes (`hfojax.runs.processes.join` first), `jax.devices()` lists
every process's devices and the same mesh spans them all; `--devices N` takes N / P
from each of the P processes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from hfojax.errors import InputError
from hfojax.runs import processes

AXIS = "devices"


def select_devices(devices) -> list:
    """`"all"` or a count -> the devices to use (over P processes: count / P of each
    process's, in process order); InputError naming the flag."""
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
    p = jax.process_count()
    if p == 1:
        return available[:n]
    local = min(sum(d.process_index == i for d in available) for i in range(p))
    if n % p or n // p > local:
        raise InputError(f"--devices {n}: over {p} processes, must be a multiple of {p} "
                         f"up to {p * local} (each process gives as many), or 'all'")
    return [d for i in range(p) for d in [d for d in available if d.process_index == i][:n // p]]


def make_mesh(devices) -> Mesh:
    return Mesh(np.asarray(select_devices(devices)), (AXIS,))


def shard_seeds(tree, mesh: Mesh):
    """Place every leaf's leading (seeds) axis across the mesh (a multiple of its size)."""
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


class Placement:
    """Where a run's `seeds` seeds live: on the default device (`devices` 1, one process),
    or over a mesh, by seed (padded to a multiple of the devices: `slots` rows) or, for
    one seed, by environment. `place` puts a state (leading seeds axis) there, `to_host`
    reads a tree back as NumPy without the padding, `pad` adds it to a host tree."""

    def __init__(self, devices, seeds: int, n_envs: int):
        self.seeds, self.n_envs = seeds, n_envs
        single = str(devices) == "1" and jax.process_count() == 1
        self.mesh = None if single else make_mesh(devices)
        n = 1 if self.mesh is None or seeds == 1 else self.mesh.size
        self.slots = -(-seeds // n) * n

    @property
    def padded(self) -> int:
        return self.slots - self.seeds

    def pad(self, tree):
        """`tree`'s leading axis of `seeds` rows with the padding's: copies of the last row."""
        if not self.padded:
            return tree
        return jax.tree.map(lambda x: jnp.concatenate(
            [x, jnp.repeat(x[-1:], self.padded, axis=0)]), tree)

    def place(self, state):
        """A TrainingState of `seeds` seeds on the devices: by seed, or by environment."""
        if self.mesh is None or self.seeds > 1:
            return self.place_rows(state)
        return shard_envs(state, self.mesh, self.n_envs)

    def place_rows(self, tree):
        """Any tree with a leading seeds axis on the devices: by seed (padded), or for one
        seed replicated."""
        if self.mesh is None:
            return tree
        if self.seeds == 1:
            return jax.device_put(tree, NamedSharding(self.mesh, PartitionSpec()))
        return shard_seeds(self.pad(tree), self.mesh)

    def to_host(self, tree):
        """`tree` (a leading seeds axis) as NumPy, gathered from every process
        (`processes.to_host`), the padding's rows dropped."""
        host = processes.to_host(tree)
        if not self.padded:
            return host
        return jax.tree.map(lambda x: x[:self.seeds], host)
