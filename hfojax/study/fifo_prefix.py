"""CE from CE + RMR's FIFO prefix: where an RMR run's replay is still the FIFO one.

With the binary reward every memory returns 0 until the first goal and RMR forgets
each one it examines, as FIFO does, so CE and CE + RMR of the same keys are one
computation up to a goal's memories' first examination. An RMR run trained with
`fifo_prefix_keeper`'s hook (`Run.train`'s `after_checkpoint`) keeps, in its run
directory,
  fifo_prefix.msgpack  the checkpoint of the last chunk at which its replay was still
                FIFO's (`fifo_prefix_limit`), hard-linked, with fifo_prefix_best.msgpack
                (its best model) and fifo_prefix.json (its iteration, its limit, and
                `final` once no later chunk can be);
CE starts there (`start_from_fifo_prefix`), as the two are one computation up to it, and
`reproduce` then removes the two .msgpack (`remove_fifo_prefix`). These are the rules,
the record and the hook.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Callable

import numpy as np

from hfojax.env.params import REWARD_BINARY
from hfojax.errors import RunError
from hfojax.learner import replay
from hfojax.learner.config import Config
from hfojax.runs.config_record import EXTENDABLE, config_diff
from hfojax.runs.files import (BEST, CHECKPOINT, atomic_write, remove_file, remove_stale_temps,
                               require_no_run)
from hfojax.runs.run import AfterCheckpoint, Run, replay_read_as

FIFO_PREFIX, FIFO_PREFIX_BEST, FIFO_PREFIX_META = (
    "fifo_prefix.msgpack", "fifo_prefix_best.msgpack", "fifo_prefix.json")
FIFO_PREFIX_FILES = frozenset((FIFO_PREFIX, FIFO_PREFIX_BEST, FIFO_PREFIX_META))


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
        remove_file(os.path.join(run_dir, name))


def has_fifo_prefix(config: Config) -> bool:
    """An RMR run with the binary reward: its memories return 0 until the first goal."""
    return config.rmr and config.reward_kind == REWARD_BINARY


def fifo_prefix_pair(source: Config, config: Config) -> bool:
    """Whether a run of `config` can start at the FIFO prefix of a run of `source`
    (`start_from_fifo_prefix`): `source` has one, and `config` is it without RMR (and
    perhaps longer or shorter: EXTENDABLE)."""
    changed = {f.name for f in dataclasses.fields(Config)
               if getattr(source, f.name) != getattr(config, f.name)}
    return has_fifo_prefix(source) and not config.rmr and \
        changed <= {"agent", "rmr"} | EXTENDABLE


def share_fifo_prefix(configs: dict) -> bool:
    """Whether CE can start at CE + RMR's FIFO prefix (`start_from_fifo_prefix`):
    both are in the study, with the binary reward, and their configs differ in RMR alone."""
    return {"ce", "ce-rmr"} <= set(configs) and fifo_prefix_pair(configs["ce-rmr"], configs["ce"])


def fifo_prefix_ready(task: dict, active: set[str]) -> bool:
    """CE waits for CE + RMR's FIFO prefix to be final, or for CE + RMR to end."""
    source = task.get("fifo_prefix_of")
    return not source or "ce-rmr" not in active or read_fifo_prefix(source)["final"]


def fifo_prefix_keeper(run: Run, log: Callable[[str], None] = print) -> AfterCheckpoint:
    """The `after_checkpoint` hook of `run.train` that keeps `run`'s FIFO prefix
    (`_keep_fifo_prefix`); RunError unless its config has one (`has_fifo_prefix`). The temp
    files of the prefix's files that a killed writer left are removed first (saying so)."""
    if not has_fifo_prefix(run.config):
        raise RunError("keep_fifo_prefix: only an RMR run with the binary reward has a "
                       "FIFO prefix (its memories return 0 until the first goal)")
    if os.path.isdir(run.run_dir):
        remove_stale_temps(run.run_dir, FIFO_PREFIX_FILES, log)
    return _keep_fifo_prefix


def _keep_fifo_prefix(run: Run, iteration: int, first_goal) -> None:
    """After a chunk's checkpoint: while the replay is still FIFO's (`fifo_prefix_limit`),
    hard-link the checkpoint (and best, first: it may be a chunk ahead, as in resume)
    as the FIFO prefix; `final` once no later chunk's end can be within the limit."""
    prefix, c = read_fifo_prefix(run.run_dir), run.config
    if prefix["final"]:
        return
    limit = fifo_prefix_limit(c, first_goal)
    if iteration <= limit:
        for name, link in ((BEST, FIFO_PREFIX_BEST), (CHECKPOINT, FIFO_PREFIX)):
            if os.path.exists(os.path.join(run.run_dir, name)):
                run.files.link(name, link)
        prefix["iteration"] = iteration
    prefix["limit"] = None if math.isinf(limit) else int(limit)
    prefix["final"] = (iteration >= c.train_iters
                       or min(iteration + c.chunk_iters, c.train_iters) > limit)
    atomic_write(os.path.join(run.run_dir, FIFO_PREFIX_META), json.dumps(prefix).encode())


def start_from_fifo_prefix(source_dir: str, config: Config, run_dir: str, devices=1) -> Run:
    """CE's run directory `run_dir`, started at the FIFO prefix that the CE + RMR run
    in `source_dir` kept (`fifo_prefix_keeper`): its state (the RMR replay read as the
    FIFO one, `replay.as_fifo`), best model and metrics rows. `config` is the source's
    without RMR, its train_iters perhaps another. Up to the prefix the two runs are one
    computation (the same keys, and RMR has kept no memory), so CE goes on from there
    to the numbers it would have reached alone. Train it with `train(resume=True)`."""
    source = Run.open(source_dir)
    changes = config_diff(source.config, config)
    if not fifo_prefix_pair(source.config, config):
        raise RunError(f"start_from_fifo_prefix of {source_dir}: the config must be the "
                       f"source's without RMR, not ({'; '.join(changes)})")
    if not os.path.exists(os.path.join(source_dir, FIFO_PREFIX)):
        raise RunError(f"{source_dir} has no {FIFO_PREFIX} (train it with "
                       f"fifo_prefix_keeper's hook)")
    run = Run(config, run_dir, source.seeds, source.seed, devices)
    require_no_run(run_dir)
    state, it, first_goal = source.load(FIFO_PREFIX)
    run.require_reaches(source_dir, it)
    run.start_from(source_dir, replay_read_as(state, rmr=False), it, first_goal,
                   changes + ["the FIFO prefix of RMR"],
                   os.path.join(source_dir, FIFO_PREFIX_BEST))
    return run
