"""Train N seeds in compiled chunks into a run directory (its files: `hfojax.runs.files`).

A run stopped at any moment leaves the last complete checkpoint; on resume the
metrics rows after it are dropped, so the run continues to the same numbers as
an uninterrupted one (the chunk function is deterministic given its state).
best.msgpack may be one chunk ahead of the checkpoint; replaying that chunk
selects the same actor again. Each checkpoint is verified when written and when
read (`run_files.CheckedFiles`); a damaged one falls back to the one before. One
process trains a run directory at a time (an flock on the directory, which the
kernel drops when the process ends, however).

Before anything is allocated or compiled, a run that cannot fit in the machine's
memory is refused (`Run.require_memory`); the first chunk says that it
compiles, and for how long. SIGINT or SIGTERM finishes the chunk and checkpoints;
a second one stops at once.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import json
import math
import os
import resource
import signal
import sys
import threading
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from hfojax import __version__
from hfojax.learner import replay
from hfojax.runs import serialize, sharding
from hfojax.learner.config import Config, from_dict
from hfojax.errors import INT32_MAX, InputError, RunError, device_errors, require_int
from hfojax.study.fifo_prefix import (fifo_prefix_limit, fifo_prefix_pair, has_fifo_prefix,
                                read_fifo_prefix)
from hfojax.env.referee import GOAL
from hfojax.runs.files import (BEST, CHECKPOINT, CHECKSUMS, CONFIG, EVALUATION, EXTENDABLE,
                              FIFO_PREFIX, FIFO_PREFIX_BEST, FIFO_PREFIX_META, FORMAT_VERSION,
                              KEPT_META, METRICS, CheckedFiles, append_metrics, atomic_write,
                              config_diff, copy_file, parse_meta, platform, platforms,
                              read_config, read_meta, read_metrics_rows, remove_stale_temps,
                              require_dir, require_no_run, run_platforms, write_metrics)
from hfojax.learner.train import Learner, evaluate_seeds, seeds_episodes, select_rows

SELECT_STREAM = 0x5E1EC7  # folded into the base seed: selection keys apart from training's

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


def _note(line: str) -> None:
    """A note outside training (evaluate, render): on stderr, beside the results."""
    print(f"hfojax: {line}", file=sys.stderr)


class Run:
    """Chunked training of `seeds` independent seeds of one config, in one vmapped program."""

    def __init__(self, config: Config, run_dir: str, seeds: int, seed: int = 0, devices=1,
                 keep_fifo_prefix: bool = False):
        self.config, self.run_dir = config, run_dir
        if keep_fifo_prefix and not has_fifo_prefix(config):
            raise RunError("keep_fifo_prefix: only an RMR run with the binary reward has a "
                           "FIFO prefix (its memories return 0 until the first goal)")
        self.keep_fifo_prefix = keep_fifo_prefix
        self.seeds = require_int("seeds", seeds, 1, INT32_MAX)
        self.seed = require_int("seed", seed, 0, 2**32 - 1)  # PRNGKey's
        self.files = CheckedFiles(run_dir)
        self._shapes, self._programs = None, {}
        self.mesh = sharding.make_mesh(devices) if str(devices) != "1" else None
        self.trainer = Learner(config)
        self._chunk = jax.jit(jax.vmap(self.trainer.run, in_axes=(0, None, None)),
                              static_argnums=2, donate_argnums=0)
        self._replay_mean_return = jax.jit(jax.vmap(self.trainer.replay_mean_return))
        if config.select_episodes:
            self._select_episodes = seeds_episodes(config, config.select_episodes)

    @classmethod
    def open(cls, run_dir: str) -> Run:
        """The Run of an existing run directory, as its config.json describes it."""
        config, seeds, seed = read_config(run_dir)
        return cls(config, run_dir, seeds, seed)

    # --- state and files ----------------------------------------------------
    def keys(self):
        return jax.random.split(jax.random.PRNGKey(self.seed), self.seeds)

    def state_shapes(self):
        """ShapeDtypeStructs of every seed's training state (nothing allocated, at any size)."""
        if self._shapes is None:
            self._shapes = jax.eval_shape(lambda: jax.vmap(self.trainer.init)(self.keys()))
        return self._shapes

    def memory_parts(self) -> dict[str, int]:
        """Bytes of each part of the training state (`STATE_PARTS`, all seeds, from
        `state_shapes`), of a chunk's metrics (on the device and on the host) and of XLA's
        working buffers at the least (the activations of acting and of an update's batch,
        positive_fraction's draws)."""
        shapes, c = self.state_shapes(), self.config
        parts = dict.fromkeys(PART_FIELDS, 0)
        for field in dataclasses.fields(shapes):
            parts[STATE_PARTS.get(field.name, "environments")] += sum(
                math.prod(s.shape) * s.dtype.itemsize
                for s in jax.tree.leaves(getattr(shapes, field.name)))
        # per iteration and seed: each environment's outcome, return and length (7 bytes)
        # and about 20 scalars
        parts["chunk metrics"] = 2 * self.seeds * c.chunk_iters * (7 * c.n_envs + 128)
        widths = sum(c.hidden) + sum(c.predictor_hidden)
        parts["working"] = self.seeds * (4 * widths * (4 * c.n_envs + 12 * c.batch_size)
                                         + 5 * c.positive_batch * c.positive_tries)
        return parts

    def require_memory(self) -> None:
        """RunError where the run cannot fit in this machine's memory (`available_memory`),
        before anything is allocated or compiled: the estimate (`PROCESS_BYTES`, and
        `STATE_FACTOR` times the state), its largest parts and their fields."""
        parts = self.memory_parts()
        outside = sum(parts[k] for k in OUTSIDE_STATE)
        state = sum(parts.values()) - outside
        devices = 1 if self.mesh is None else self.mesh.size
        for kind, limit, source in available_memory():
            share = 1 / devices if kind == "device memory" else 1
            need = PROCESS_BYTES[kind] + share * (STATE_FACTOR[kind] * state + outside)
            if need > limit:
                raise RunError(
                    f"this run needs about {_bytes(need)} of {kind}, more than the "
                    f"{_bytes(limit)} {source}: {_largest(parts)}, for {self.seeds} seed(s) x "
                    f"{self.config.n_envs} environments; make those fields or --seeds smaller")

    def fresh_state(self):
        return self.place(jax.jit(jax.vmap(self.trainer.init))(self.keys()))

    def place(self, state):
        """Shard the state over the devices: by seed, or by environment for one seed."""
        if self.mesh is None:
            return state
        if self.seeds == 1:
            return sharding.shard_envs(state, self.mesh, self.config.n_envs)
        return sharding.shard_seeds(state, self.mesh)

    def write_config(self, kept: dict | None = None) -> None:
        """config.json, on this platform; `kept`: a stored config.json whose KEPT_META
        fields stay (a branch's origin, the platform it started on and its changes)."""
        path = os.path.join(self.run_dir, CONFIG)
        os.makedirs(self.run_dir, exist_ok=True)
        meta = {"format_version": FORMAT_VERSION, "hfojax": __version__, "seeds": self.seeds,
                "seed": self.seed, "config": dataclasses.asdict(self.config),
                "platform": platform()}
        meta.update({k: v for k, v in (kept or {}).items() if k in KEPT_META})
        atomic_write(path, json.dumps(meta, indent=1).encode())

    def note_platform(self, meta: dict, iteration: int, log: Callable[[str], None]) -> bool:
        """On a resume: whether this platform differs from the run's latest (then noted in
        the log and appended to meta's `platform_changes`). A run whose config.json
        predates the record is not checked."""
        latest = platforms(meta)[-1]
        now = platform()
        if latest in (None, now):
            return False
        log(f"note: {self.run_dir} ran on {latest} up to iteration {iteration}; on {now} it "
            f"goes on to other numbers than it would have there (RESULTS.md)")
        meta["platform_changes"] = meta.get("platform_changes", []) + [
            {"iteration": iteration, "platform": now}]
        return True

    def check_resumable(self) -> tuple[Config, dict]:
        """The stored config and config.json as stored; RunError unless the run directory
        holds this config, seeds and base seed. Only `train_iters` and the preset's name
        may differ (EXTENDABLE)."""
        meta = read_meta(self.run_dir)
        stored, seeds, seed = parse_meta(self.run_dir, meta)
        diff = config_diff(stored, self.config, ignore=EXTENDABLE)
        if (seeds, seed) != (self.seeds, self.seed):
            diff.append(f"seeds, seed: {seeds}, {seed} -> {self.seeds}, {self.seed}")
        if diff:
            raise RunError(f"{self.run_dir}: the config differs from the run's "
                           f"({'; '.join(diff)}); only train_iters may change on resume")
        return stored, meta

    @classmethod
    def from_fifo_prefix(cls, source_dir: str, config: Config, run_dir: str,
                         devices=1) -> Run:
        """CE's run directory `run_dir`, started at the FIFO prefix that the CE + RMR run
        in `source_dir` kept (`keep_fifo_prefix`): its state (the RMR replay read as the
        FIFO one, `replay.as_fifo`), best model and metrics rows. `config` is the source's
        without RMR, its train_iters perhaps another. Up to the prefix the two runs are one
        computation (the same keys, and RMR has kept no memory), so CE goes on from there
        to the numbers it would have reached alone. Train it with `train(resume=True)`."""
        source = cls.open(source_dir)
        changes = config_diff(source.config, config)
        if not fifo_prefix_pair(source.config, config):
            raise RunError(f"from_fifo_prefix of {source_dir}: the config must be the "
                           f"source's without RMR, not ({'; '.join(changes)})")
        if not os.path.exists(os.path.join(source_dir, FIFO_PREFIX)):
            raise RunError(f"{source_dir} has no {FIFO_PREFIX} (train it with keep_fifo_prefix)")
        run = cls(config, run_dir, source.seeds, source.seed, devices)
        require_no_run(run_dir)
        state, it, first_goal = source.load(FIFO_PREFIX)
        run.require_reaches(source_dir, it)
        run.start_from(source_dir, replay_read_as(state, rmr=False), it, first_goal,
                       changes + ["the FIFO prefix of RMR"],
                       os.path.join(source_dir, FIFO_PREFIX_BEST))
        return run

    def require_reaches(self, source_dir: str, iteration: int) -> None:
        """RunError where this run's config ends before `iteration`, its source's."""
        if self.config.train_iters < iteration:
            raise RunError(f"Config.train_iters = {self.config.train_iters}: {source_dir} is "
                           f"at iteration {iteration}, a branch of it cannot be shorter")

    def start_from(self, source_dir: str, state, iteration: int, first_goal,
                   changes: list[str], best: str | None) -> None:
        """This run's directory as a branch of `source_dir`'s: `state` as its checkpoint at
        `iteration`, the best model file `best` where it exists and the config selects, the
        source's metrics rows up to `iteration`, then its config.json with its origin (and
        where the source was trained: `run_platforms`); train it with `train(resume=True)`."""
        os.makedirs(self.run_dir, exist_ok=True)
        self.save(state, iteration, first_goal)
        if best and self.config.select_episodes and os.path.exists(best):
            self.copy_best(best)
        if os.path.exists(os.path.join(source_dir, METRICS)):
            copy_file(os.path.join(source_dir, METRICS), os.path.join(self.run_dir, METRICS))
        self.truncate_metrics(iteration)
        self.write_config({"branched_from": {"run": source_dir, "iteration": iteration,
                                             "changes": changes,
                                             "platforms": run_platforms(source_dir)}})

    def _keep_fifo_prefix(self, iteration: int, first_goal) -> None:
        """After a chunk's checkpoint: while the replay is still FIFO's (`fifo_prefix_limit`),
        hard-link the checkpoint (and best, first: it may be a chunk ahead, as in resume)
        as the FIFO prefix; `final` once no later chunk's end can be within the limit."""
        prefix, c = read_fifo_prefix(self.run_dir), self.config
        if prefix["final"]:
            return
        limit = fifo_prefix_limit(c, first_goal)
        if iteration <= limit:
            for name, link in ((BEST, FIFO_PREFIX_BEST), (CHECKPOINT, FIFO_PREFIX)):
                if os.path.exists(os.path.join(self.run_dir, name)):
                    self.files.link(name, link)
            prefix["iteration"] = iteration
        prefix["limit"] = None if math.isinf(limit) else int(limit)
        prefix["final"] = (iteration >= c.train_iters
                           or min(iteration + c.chunk_iters, c.train_iters) > limit)
        atomic_write(os.path.join(self.run_dir, FIFO_PREFIX_META), json.dumps(prefix).encode())

    def _policy_params(self, state):
        """Every seed's greedy exploiter (`Learner.policy_params`), leading seed axis."""
        return jax.vmap(lambda agent: self.trainer.policy_params(agent))(state.exploiter)

    def fresh_best(self, state) -> dict:
        """No selection yet: success -1, so the first selection keeps its actor."""
        return _best(jax.tree.map(jnp.copy, self._policy_params(state)),
                     np.full(self.seeds, -1.0, np.float32), np.full(self.seeds, -1, np.int64), 0)

    def select(self, state, iteration: int, best: dict) -> tuple[dict, np.ndarray]:
        """The reference code's model selection: `select_episodes` greedy episodes per
        seed (keys from the base seed and the iteration, not the test's); a seed keeps
        the new actor when it scores at least as often as its best so far (ties: the
        later, more trained one). Returns the new best and this selection's success."""
        key = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(self.seed), SELECT_STREAM),
                                 iteration)
        current = self._policy_params(state)
        counts = self._select_episodes(jax.random.split(key, self.seeds), self.trainer.params,
                                      current)
        success = (np.asarray(counts["outcomes"])[:, GOAL] / self.config.select_episodes
                   ).astype(np.float32)
        better = success >= best["success"]
        actor_params = select_rows(jnp.asarray(better), current, best["actor_params"])
        return _best(actor_params, np.where(better, success, best["success"]),
                     np.where(better, iteration, best["iteration"]), iteration), success

    def save_best(self, best: dict) -> None:
        self.files.write(BEST, serialize.to_chunks(best), self._record(best["last_iteration"]))

    def copy_best(self, source: str, log: Callable[[str], None] = _note) -> None:
        """`source` (another run's best model file), read verified, as this run's best.msgpack."""
        data, record, _ = CheckedFiles(os.path.dirname(source)).read(os.path.basename(source),
                                                                     log)
        self.files.write(BEST, data, self._record(record.get("iteration", 0)))

    def load_best(self, log: Callable[[str], None] = _note) -> dict:
        """best.msgpack (each seed's best actor), verified; RunError if the run has none or
        no good version of it."""
        if not self.config.select_episodes:
            raise RunError(f"{self.run_dir!r} keeps no best model (Config.select_episodes = 0)")
        if not self.files.exists(BEST):
            raise RunError(f"{self.run_dir!r} has no best model yet ({BEST})")
        target = _best(jax.eval_shape(self._policy_params, self.state_shapes()),
                       np.zeros(self.seeds, np.float32), np.zeros(self.seeds, np.int64), 0)
        best = self._restore(BEST, target, log)
        best["actor_params"] = jax.tree.map(jnp.asarray, best["actor_params"])
        return best

    def exploiters(self, model: str = "last",
                   log: Callable[[str], None] = _note) -> tuple[dict, int, dict]:
        """Every seed's exploiter actor (leading seed axis) of `model`: "last" (the
        checkpoint's) or "best" (kept by selection); its iteration (the last selection's
        for "best"), and per seed where it came from."""
        if model not in EVALUATION:
            raise RunError(f"model {model!r}: choose one of {sorted(EVALUATION)}")
        if model == "best":
            best = self.load_best(log)
            return best["actor_params"], int(best["last_iteration"]), {
                "selected_iteration": [int(i) for i in best["iteration"]],
                "selection_success": [float(x) for x in best["success"]],
                "selection_episodes": self.config.select_episodes}
        state, it, first_goal = self.load(log=log)
        return self._policy_params(state), it, {
            "first_goal_iteration": [int(g) for g in first_goal]}

    def _restore(self, name: str, target, log: Callable[[str], None],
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

    def _record(self, iteration: int) -> dict:
        """What checksums.json keeps beside a file's SHA-256: its iteration and the run it
        belongs to, which a reader checks (`_require_written_for`)."""
        return {"iteration": int(iteration), "seeds": self.seeds, "seed": self.seed,
                "config": dataclasses.asdict(self.config)}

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
        diff += [f"{k}: {record.get(k)!r} -> {getattr(self, k)!r}" for k in ("seeds", "seed")
                 if record.get(k) != getattr(self, k)]
        if diff:
            raise RunError(f"{os.path.join(self.run_dir, CONFIG)} does not describe the run "
                           f"that {name} was written for ({'; '.join(diff)}: the checkpoint's "
                           f"-> this config's); was it edited? Only train_iters may change "
                           f"(train --resume DIR --set train_iters=N)")

    def save(self, state, iteration: int, first_goal) -> None:
        """The checkpoint of `iteration`, verified on disk before it replaces the last one."""
        self.files.write(CHECKPOINT, serialize.to_chunks(
            {"state": state, "iteration": np.int64(iteration),
             "first_goal": np.asarray(first_goal, np.int64)}), self._record(iteration))

    def load(self, name: str = CHECKPOINT, log: Callable[[str], None] = _note):
        """(state, iteration, first_goal) of the last good checkpoint (or of the checkpoint
        file `name`); RunError if there is none, or it does not fit in memory."""
        if not self.files.exists(name):
            raise RunError(f"{self.run_dir!r} has no checkpoint yet ({name})")
        self.require_memory()
        target = {"state": self.state_shapes(), "iteration": np.int64(0),
                  "first_goal": np.zeros(self.seeds, np.int64)}
        restored = self._restore(name, target, log, _upgrade_checkpoint)
        state = self.place(jax.tree.map(jnp.asarray, restored["state"]))
        return state, int(restored["iteration"]), np.asarray(restored["first_goal"])

    def truncate_metrics(self, iteration: int) -> list[dict]:
        """Keep the metrics rows up to `iteration` (those of the last checkpoint); returns them."""
        path = os.path.join(self.run_dir, METRICS)
        if not os.path.exists(path):
            return []
        rows = [r for r in read_metrics_rows(path) if int(r["iteration"]) <= iteration]
        write_metrics(path, rows)
        return rows

    # --- the loop -------------------------------------------------------------
    @contextlib.contextmanager
    def exclusive(self):
        """Hold the run directory against a second trainer (a second `reproduce` into the
        same --out would append to the same metrics.csv): an flock on the directory."""
        require_dir(self.run_dir)
        fd = os.open(self.run_dir, os.O_RDONLY)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise RunError(f"{self.run_dir} is being trained by another process; let it "
                               f"end, or stop it (its last checkpoint is kept), then resume") from None
            yield
        finally:
            os.close(fd)  # releases the lock

    def train(self, resume: bool = False, log: Callable[[str], None] = print,
              max_chunks: int | None = None,
              progress: Callable[[dict], None] | None = None) -> int:
        """Train to `config.train_iters`; returns a process exit code.

        After each chunk `progress` gets its record (`progress_record`; by default
        `log` gets its `progress_line`). SIGINT / SIGTERM finish the current chunk,
        checkpoint and return 0; a second one raises KeyboardInterrupt at once. A
        non-finite quantity returns 3 before its chunk is written, keeping the last good
        checkpoint. A resume of a run stopped before its first checkpoint starts it
        from its config.json; a start where a checkpoint is is refused.
        """
        self.require_memory()
        if not resume:
            os.makedirs(self.run_dir, exist_ok=True)
        progress = progress or (lambda record: log(progress_line(record)))
        with self.exclusive(), device_errors(SIZE_FIELDS):
            stale = remove_stale_temps(self.run_dir)
            if stale:
                log(f"removed {', '.join(stale)} from {self.run_dir}: a killed write's temp files")
            return self._train(resume, log, max_chunks, progress)

    def _start(self, resume: bool, log: Callable[[str], None]):
        """(state, iteration, first goals, episodes and wall seconds of the metrics rows
        kept, whether a checkpoint was resumed): the last good checkpoint's or a fresh one."""
        c = self.config
        if resume and not self.files.exists(CHECKPOINT):
            self.check_resumable()
            log(f"{self.run_dir} has no checkpoint yet (it stopped in its first chunk): "
                f"training it from iteration 0, as its {CONFIG} says")
            resume = False
        elif not resume and self.files.exists(CHECKPOINT):
            raise RunError(f"{self.run_dir} already holds a run ({CHECKPOINT}); resume it, or "
                           f"train into another directory")
        if not resume:
            self.write_config()
            self.truncate_metrics(0)  # rows of a first chunk that reached no checkpoint
            return self.fresh_state(), 0, np.full(self.seeds, -1, np.int64), 0, 0.0, False
        stored, meta = self.check_resumable()
        state, it, first_goal = self.load(log=log)
        if c.train_iters < it:
            raise RunError(f"Config.train_iters = {c.train_iters}: the run is at "
                           f"iteration {it}, it cannot be shortened")
        earlier = self.truncate_metrics(it)  # first: a metrics.csv it refuses changes nothing
        meta = {"platform": None, **meta}  # older runs: platform unknown
        moved = self.note_platform(meta, it, log)
        if moved or config_diff(stored, c):  # record the new length, preset or platform
            self.write_config(meta)
        log(f"resuming {self.run_dir} at iteration {it}")
        return (state, it, first_goal, sum(int(r["episodes"]) for r in earlier),
                float(earlier[-1]["wall_s"]) if earlier else 0.0, True)

    def _compiled(self, state, it: int, n: int, log: Callable[[str], None]):
        """The chunk program of `n` iterations and the seconds spent compiling it: compiled
        on first use, saying so (a signal meanwhile is handled at once)."""
        if n in self._programs:
            return self._programs[n], 0.0
        log(f"compiling the training program ({self.seeds} seed(s) x {self.config.n_envs} "
            f"environments, {n} iterations a chunk)...")
        t = time.perf_counter()
        self._programs[n] = _interruptible(
            lambda: self._chunk.lower(state, jnp.int32(it), n).compile())
        seconds = time.perf_counter() - t
        log(f"compiled in {seconds:.1f} s")
        return self._programs[n], seconds

    def _train(self, resume: bool, log: Callable[[str], None], max_chunks: int | None,
               progress: Callable[[dict], None]) -> int:
        c = self.config
        state, it, first_goal, done, wall_before, resumed = self._start(resume, log)
        best = None
        if c.select_episodes:
            kept = resumed and self.files.exists(BEST)
            best = self.load_best(log) if kept else self.fresh_best(state)
        stop = {"signal": None}

        def handler(signum, _frame):
            if stop["signal"] is not None:
                raise KeyboardInterrupt  # a second signal: at once, the chunk lost
            stop["signal"] = signum
            log(f"{signal.Signals(signum).name}: finishing the current chunk, then checkpointing "
                f"(again: stop at once, without this chunk)")

        old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
        t0, it0, chunks, total_episodes, compiling = time.perf_counter(), it, 0, 0, 0.0
        try:
            while it < c.train_iters and stop["signal"] is None:
                n = min(c.chunk_iters, c.train_iters - it)
                program, seconds = self._compiled(state, it, n, log)
                compiling += seconds
                if stop["signal"] is not None:
                    break  # stopped while compiling: nothing to checkpoint
                new_state, metrics = program(state, jnp.int32(it))
                metrics = jax.device_get(_ready(metrics))
                metrics["replay_mean_return"] = np.asarray(self._replay_mean_return(new_state))
                new_best = best
                if best is not None:
                    new_best, metrics["select_success"] = self.select(new_state, it + n, best)
                bad = _first_non_finite(metrics, it)
                if bad:
                    kept = (f"the last good checkpoint (iteration {it}) is kept in {self.run_dir}"
                            if self.files.exists(CHECKPOINT) else
                            f"nothing was checkpointed ({self.run_dir} holds its config only)")
                    log(f"error: non-finite {bad}; stopped, {kept}")
                    return 3
                state, best = new_state, new_best
                rows, first_goal = _rows(metrics, it, n, c, first_goal,
                                         wall_before + time.perf_counter() - t0)
                it += n
                chunks += 1
                total_episodes += sum(r["episodes"] for r in rows)
                append_metrics(os.path.join(self.run_dir, METRICS), rows)
                if best is not None:
                    self.save_best(best)
                self.save(state, it, first_goal)
                if self.keep_fifo_prefix:
                    self._keep_fifo_prefix(it, first_goal)
                # the rate and ETA count training, not compiling
                progress(progress_record(c, rows, it, it0,
                                         time.perf_counter() - t0 - compiling,
                                         total_episodes, done))
                if max_chunks is not None and chunks >= max_chunks:
                    break
        finally:
            for s, h in old.items():
                signal.signal(s, h)
        if stop["signal"] is not None:
            log(f"stopped at iteration {it}; resume with: hfojax train --resume {self.run_dir}")
        return 0


def _best(actor_params, success, iteration, last_iteration) -> dict:
    """best.msgpack's record: each seed's kept actor (its `Learner.policy_params`: with
    MP-DQN the actor and the critic that picks the kind), its selection success and
    iteration, and the iteration of the last selection."""
    return {"actor_params": actor_params, "success": np.asarray(success, np.float32),
            "iteration": np.asarray(iteration, np.int64),
            "last_iteration": np.int64(last_iteration)}


def _upgrade_checkpoint(raw, target):
    """A checkpoint written before `TrainingState.explorer_acts` existed was made with
    `Config.explorer_choice = "step"` (its only rule then), which only records that field:
    it takes the target's (False everywhere)."""
    state = raw.get("state") if isinstance(raw, dict) else None
    if isinstance(state, dict) and "explorer_acts" not in state:
        shape = target["state"].explorer_acts
        state["explorer_acts"] = np.zeros(shape.shape, shape.dtype)
    return raw


def replay_read_as(state, rmr: bool):
    """A training state with its replay read as the buffer `rmr` names (`replay.read_as`)."""
    return state.replace(replay=replay.read_as(state.replay, rmr))


def _first_unlike(target, restored) -> str | None:
    """'<path>: shape S where T was expected' for the first leaf of `restored` whose shape is
    not its `target` leaf's (a ShapeDtypeStruct or an array), else None."""
    got = jax.tree_util.tree_structure(target).flatten_up_to(restored)
    for (path, want), value in zip(jax.tree_util.tree_flatten_with_path(target)[0], got):
        if np.shape(value) != tuple(want.shape):
            return (f"{jax.tree_util.keystr(path)}: shape {np.shape(value)} where "
                    f"{tuple(want.shape)} was expected")
    return None


LOSSES = ("critic_loss", "actor_loss", "q", "explorer_critic_loss", "explorer_actor_loss",
          "predictor_loss")


def _first_non_finite(metrics: dict, start: int) -> str | None:
    """'critic_loss at iteration N (seed S)' for a chunk's first non-finite quantity (by
    iteration, then seed): a metric, or a loss or parameter that `finite` flags; else None."""
    steps = np.shape(metrics["finite"])[1]
    first = {}  # name -> its first (step, seed)
    for name, value in metrics.items():
        value = np.asarray(value)
        if name == "finite" or np.issubdtype(value.dtype, np.floating):
            bad = ~value if name == "finite" else ~np.isfinite(value)
            if bad.any():
                first[name] = _first_cell(bad, steps)
    if not first:
        return None
    step, seed = min(first.values())
    names = [k for k in (*LOSSES, *sorted(first)) if k != "finite" and first.get(k) == (step, seed)]
    return f"{names[0] if names else 'parameter'} at iteration {start + step + 1} (seed {seed})"


def _first_cell(bad: np.ndarray, steps: int) -> tuple[int, int]:
    """(step, seed) of the first True of a metric's mask: [seeds] (the chunk's end) or
    [seeds, steps, ...]."""
    if bad.ndim == 1:
        return steps - 1, int(np.argmax(bad))
    seed, step = np.argwhere(bad.reshape(bad.shape[0], bad.shape[1], -1).any(-1)).T
    i = np.lexsort((seed, step))[0]
    return int(step[i]), int(seed[i])


def _ready(tree):
    """`tree` once its arrays are computed, polled so that signal handlers run meanwhile
    (a blocking wait would hold them until the chunk ends)."""
    leaves = jax.tree.leaves(tree)
    while not all(leaf.is_ready() for leaf in leaves):
        time.sleep(0.02)
    return tree


def _interruptible(fn: Callable):
    """fn() run in another thread while this one waits for it, so that signal handlers
    run meanwhile (an exception it raises is raised here)."""
    out = {}

    def target():
        try:
            out["value"] = fn()
        except BaseException as exc:  # noqa: BLE001 (raised again below)
            out["error"] = exc

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    while thread.is_alive():
        thread.join(0.1)
    if "error" in out:
        raise out["error"]
    return out["value"]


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


def _mean(x, mask):
    return float(np.sum(np.where(mask, x, 0.0)) / max(np.sum(mask), 1))


def _rows(metrics, start: int, n: int, c: Config, first_goal, wall: float):
    rows = []
    first_goal = first_goal.copy()
    for s in range(metrics["episodes"].shape[0]):
        done = metrics["episode_outcome"][s] != 0
        goals = int(metrics["goals"][s].sum())
        episodes = int(metrics["episodes"][s].sum())
        if first_goal[s] < 0 and goals:
            first_goal[s] = start + int(np.argmax(metrics["goals"][s] > 0))
        upd = np.asarray(metrics["updated"][s])
        rows.append({
            "seed": s, "chunk": (start + n - 1) // c.chunk_iters, "iteration": start + n,
            "env_steps": (start + n) * c.n_envs, "episodes": episodes, "goals": goals,
            "goal_rate": round(goals / max(episodes, 1), 5),
            "outs": int(metrics["outs"][s].sum()), "timeouts": int(metrics["timeouts"][s].sum()),
            "kicks": int(metrics["kicks"][s].sum()),
            "mean_return": round(_mean(metrics["episode_return"][s], done), 5),
            "mean_length": round(_mean(metrics["episode_length"][s], done), 2),
            "epsilon": round(float(metrics["epsilon"][s, -1]), 5),
            **{k: round(_mean(metrics[k][s], upd), 6) if k in metrics else ""
               for k in ("critic_loss", "actor_loss", "q", "explorer_critic_loss",
                         "predictor_loss")},
            "intrinsic_mean": round(float(np.mean(metrics["intrinsic_mean"][s])), 5),
            "replay_size": int(metrics["replay_size"][s, -1]),
            "replay_mean_return": round(float(metrics["replay_mean_return"][s]), 5),
            "select_success": (round(float(metrics["select_success"][s]), 4)
                               if "select_success" in metrics else ""),
            "first_goal_iteration": int(first_goal[s]), "wall_s": round(wall, 1)})
    return rows, first_goal


def progress_record(c: Config, rows, it: int, it0: int, wall: float, total_episodes: int,
                    done_before: int) -> dict:
    """After a chunk: the agent, the iteration of its total, the episodes done (since
    iteration 0, all seeds), the last chunk's goal rate, epsilon, and episodes per second
    and the ETA in seconds (both from this process's `total_episodes` and `wall`);
    `done_before`: the episodes of the metrics rows a resumed run started from."""
    episodes = sum(r["episodes"] for r in rows)
    rate = (it - it0) / max(wall, 1e-9)
    return {"agent": c.agent, "iteration": it, "total": c.train_iters,
            "episodes": done_before + total_episodes,
            "goal_rate": sum(r["goals"] for r in rows) / max(episodes, 1),
            "epsilon": float(np.mean([r["epsilon"] for r in rows])),
            "episodes_per_s": total_episodes / max(wall, 1e-9),
            "eta_s": (c.train_iters - it) / max(rate, 1e-9)}


def progress_line(record: dict) -> str:
    """A progress record as the line the training prints."""
    r = record
    return (f"[{r['agent']}] it {r['iteration']}/{r['total']}  episodes {r['episodes']}  "
            f"goal rate {r['goal_rate']:.3f} (last chunk)  epsilon {r['epsilon']:.3f}  "
            f"{r['episodes_per_s']:.0f} episodes/s  ETA {fmt_time(r['eta_s'])}")


def fmt_time(seconds: float) -> str:
    """`3h07m` from an hour on, `7m05s` below."""
    seconds = int(seconds)
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m" if seconds >= 3600 else \
        f"{seconds // 60}m{seconds % 60:02d}s"


def evaluate_run(run_dir: str, episodes: int, seed: int = 1234, model: str = "last") -> dict:
    """Greedy test episodes of every seed's exploiter (`Run.exploiters`), all seeds in one
    program; writes evaluation.json or evaluation_best.json. Both models play the same
    test episodes' keys (seed s: PRNGKey(seed + s)), unlike the selection's."""
    # checked before the checkpoint is read (make_episodes checks episodes again, later)
    episodes = require_int("episodes", episodes, 1, INT32_MAX)
    seed = require_int("seed", seed, 0, 2**32 - 1)
    run = Run.open(run_dir)
    # the goal episodes' steps are summed in an int32; seed s plays from PRNGKey(seed + s)
    require_int("episodes", episodes, 1, INT32_MAX // run.config.staging_window)
    require_int("seed", seed, 0, 2**32 - run.seeds)
    remove_stale_temps(run_dir)
    with device_errors("--episodes, hidden, seeds"):
        actors, it, extra = run.exploiters(model)
        keys = jnp.stack([jax.random.PRNGKey(seed + s) for s in range(run.seeds)])
        per_seed = evaluate_seeds(actors, run.config, keys, episodes)
    result = {"model": model, "iteration": it, "episodes": episodes,
              "success_rate": [r["success_rate"] for r in per_seed],
              "steps_to_goal": [r["steps_to_goal"] for r in per_seed],
              "shares": [r["shares"] for r in per_seed], **extra}
    atomic_write(os.path.join(run_dir, EVALUATION[model]), json.dumps(result, indent=1).encode())
    return result
