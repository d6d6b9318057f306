"""CE from CE + RMR's FIFO prefix: where an RMR run's replay is still the FIFO one.

With the binary reward every memory returns 0 until the first goal and RMR forgets
each one it examines, as FIFO does, so CE and CE + RMR of the same keys are one
computation up to a goal's memories' first examination. An RMR run with
`keep_fifo_prefix` keeps its checkpoint of the last chunk before that (`Run`), and
CE starts there (`Run.from_fifo_prefix`); these are the rules and the record.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os

import numpy as np

from hfojax.learner import replay
from hfojax.learner.config import Config
from hfojax.env.params import REWARD_BINARY
from hfojax.runs.files import EXTENDABLE, FIFO_PREFIX, FIFO_PREFIX_BEST, FIFO_PREFIX_META


def fifo_prefix_limit(config: Config, first_goal) -> float:
    """The last iteration count at which an RMR run with the binary reward still holds
    the FIFO replay (inf before any goal). Every memory before the first goal returns 0
    and is forgotten when examined, as FIFO forgets; a goal at iteration g (the earliest
    of the seeds') is staged, so its memories reach the replay from iteration g + 1 on and
    are examined `replay.first_examination` iterations later at the soonest, after
    iteration g + capacity // n_envs; the limit stops there, one iteration short."""
    goals = np.asarray(first_goal)
    goals = goals[goals >= 0]
    if not goals.size:
        return math.inf
    return int(goals.min()) + replay.first_examination(config.replay_capacity, config.n_envs)


def read_fifo_prefix(run_dir: str) -> dict:
    """fifo_prefix.json: the prefix's iteration, whether it is final, and its limit
    (`fifo_prefix_limit`, None before any goal); none yet: iteration 0."""
    path = os.path.join(run_dir, FIFO_PREFIX_META)
    if not os.path.exists(path):
        return {"iteration": 0, "final": False, "limit": None}
    with open(path) as f:
        return {"limit": None, **json.load(f)}


def fifo_prefix_reach(prefix: dict, config: Config) -> int:
    """The iteration a FIFO prefix (`read_fifo_prefix`) of a run of `config` reaches at
    the least: its own once final; else the last chunk's end within its limit, which a
    goal in the next iteration would set where none has come."""
    if prefix["final"]:
        return prefix["iteration"]
    limit = prefix["limit"]
    if limit is None:
        limit = fifo_prefix_limit(config, [prefix["iteration"]])
    reach = min(limit - limit % config.chunk_iters, config.train_iters)
    return max(prefix["iteration"], reach)


def remove_fifo_prefix(run_dir: str) -> None:
    """Remove the FIFO prefix's checkpoint and best model (a CE run has started from them;
    once the checkpoint moves on, the prefix is a copy of its own: 1.5 GB at the `quick`
    preset). fifo_prefix.json stays, the record of where the prefix was."""
    for name in (FIFO_PREFIX, FIFO_PREFIX_BEST):
        with contextlib.suppress(FileNotFoundError):
            os.remove(os.path.join(run_dir, name))


def has_fifo_prefix(config: Config) -> bool:
    """An RMR run with the binary reward: its memories return 0 until the first goal."""
    return config.rmr and config.reward_kind == REWARD_BINARY


def fifo_prefix_pair(source: Config, config: Config) -> bool:
    """Whether a run of `config` can start at the FIFO prefix of a run of `source`
    (`Run.from_fifo_prefix`): `source` has one, and `config` is it without RMR (and
    perhaps longer or shorter: EXTENDABLE)."""
    changed = {f.name for f in dataclasses.fields(Config)
               if getattr(source, f.name) != getattr(config, f.name)}
    return has_fifo_prefix(source) and not config.rmr and \
        changed <= {"agent", "rmr"} | EXTENDABLE
