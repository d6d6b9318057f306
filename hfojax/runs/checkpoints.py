"""A run's checkpoint files saved and restored: verified (`checksums.CheckedFiles`), each
version recorded with the run it was written for, which a reader checks, and checked to
hold the state its config describes."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from hfojax.errors import InputError, RunError
from hfojax.learner.config import Config, from_dict
from hfojax.runs import processes, serialize
from hfojax.runs.checksums import CheckedFiles
from hfojax.runs.config_record import EXTENDABLE, config_diff, slice_record
from hfojax.runs.files import CHECKPOINT, CHECKSUMS, CONFIG


class Checkpoints:
    """The checkpoint files of the run of `config`, `seeds` and base `seed` in `run_dir`,
    which holds seeds `seed_slice` = (A, B) of them (A to B - 1; None: all)."""

    def __init__(self, run_dir: str, config: Config, seeds: int, seed: int,
                 seed_slice: tuple[int, int] | None = None):
        self.run_dir, self.config, self.seed, self.seed_slice = run_dir, config, seed, seed_slice
        self.total_seeds = seeds
        self.seeds = seeds if seed_slice is None else seed_slice[1] - seed_slice[0]  # held
        self.files = CheckedFiles(run_dir)

    def record(self, iteration: int) -> dict:
        """What checksums.json keeps beside a file's SHA-256: its iteration and the run it
        belongs to, which a reader checks (`_require_written_for`)."""
        return {"iteration": int(iteration), "seeds": self.total_seeds, "seed": self.seed,
                **slice_record(self.seed_slice), "config": dataclasses.asdict(self.config)}

    def write(self, name: str, data, iteration: int) -> None:
        """`data` (buffers, of host arrays) as the file `name` of `iteration`, verified
        (`CheckedFiles.write`); by the writing process alone (`processes.is_writer`)."""
        if processes.is_writer():
            self.files.write(name, data, self.record(iteration))

    def save(self, state, iteration: int, first_goal) -> None:
        """The checkpoint of `iteration`, verified on disk before it replaces the last one."""
        self.write(CHECKPOINT, serialize.to_chunks(
            {"state": state, "iteration": np.int64(iteration),
             "first_goal": np.asarray(first_goal, np.int64)}), iteration)

    def load(self, name: str, shapes, log: Callable[[str], None]):
        """(state, iteration, first_goal) of the checkpoint file `name`'s last good version,
        the state of the ShapeDtypeStructs `shapes`, on the default device."""
        target = {"state": shapes, "iteration": np.int64(0),
                  "first_goal": np.zeros(self.seeds, np.int64)}
        restored = self.restore(name, target, log, _upgrade_checkpoint)
        return (jax.tree.map(jnp.asarray, restored["state"]), int(restored["iteration"]),
                np.asarray(restored["first_goal"]))

    def restore(self, name: str, target, log: Callable[[str], None],
                upgrade=lambda raw, target: raw):
        """`target`'s pytree (its arrays' ShapeDtypeStructs) from the run's file `name`,
        verified (`CheckedFiles.read`), the raw state dict passed through `upgrade` first;
        RunError if it does not hold it or was written for another run."""
        path = self.files.path(name)
        data, record, verified = self.files.read(name, log)
        self._require_written_for(record, name)
        try:
            raw = upgrade(serialization.msgpack_restore(data), target)
            del data
            restored = serialization.from_state_dict(target, raw)
        except Exception as exc:  # msgpack / structure errors all mean "corrupt"
            raise RunError(f"{path} is corrupt or truncated ({type(exc).__name__}: "
                           f"{str(exc)[:120]})") from None
        unlike = _first_unlike(target, restored)
        if unlike:
            raise RunError(f"{path} does not hold the state that {CONFIG} describes ({unlike}): "
                           f"were {CONFIG}'s sizes (n_envs, replay_capacity, hidden, seeds, ...) "
                           f"edited? Else the file is corrupt")
        if not verified:
            self.files.note_unverified(log)
        return restored

    def _require_written_for(self, record: dict, name: str) -> None:
        """RunError where the file `name` was written for another run than this one's config
        (config.json edited against its checkpoint): each field and both values."""
        if "config" not in record:
            return  # written by an earlier hfojax
        try:
            written = from_dict(record["config"])
        except (InputError, TypeError) as exc:
            raise RunError(f"{self.files.path(CHECKSUMS)}: the config recorded for {name} is "
                           f"not a valid one ({exc})") from None
        diff = config_diff(written, self.config, ignore=EXTENDABLE)
        mine = {"seeds": self.total_seeds, "seed": self.seed,
                "seed_slice": slice_record(self.seed_slice).get("seed_slice")}
        diff += [f"{k}: {record.get(k)!r} -> {v!r}" for k, v in mine.items()
                 if record.get(k) != v]
        if diff:
            raise RunError(f"{os.path.join(self.run_dir, CONFIG)} does not describe the run "
                           f"that {name} was written for ({'; '.join(diff)}: the checkpoint's "
                           f"-> this config's); was it edited? Only train_iters may change "
                           f"(train --resume DIR --set train_iters=N)")


# Fields of older checkpoints' training states that no code reads now: `explorer_acts`
# recorded who played the last step, for the per-episode rule `Config.explorer_choice`
# removed after 88319a0 (checkpoints from 32e8b5b to 88319a0 hold it).
RETIRED_STATE_FIELDS = ("explorer_acts",)


def _upgrade_checkpoint(raw, target):
    """An older checkpoint's raw state dict without `RETIRED_STATE_FIELDS`."""
    state = raw.get("state") if isinstance(raw, dict) else None
    if isinstance(state, dict):
        for name in RETIRED_STATE_FIELDS:
            state.pop(name, None)
    return raw


def _first_unlike(target, restored) -> str | None:
    """'<path>: shape S where T was expected' for the first leaf of `restored` whose shape is
    not its `target` leaf's (a ShapeDtypeStruct or an array), else None."""
    got = jax.tree_util.tree_structure(target).flatten_up_to(restored)
    for (path, want), value in zip(jax.tree_util.tree_flatten_with_path(target)[0], got):
        if np.shape(value) != tuple(want.shape):
            return (f"{jax.tree_util.keystr(path)}: shape {np.shape(value)} where "
                    f"{tuple(want.shape)} was expected")
    return None
