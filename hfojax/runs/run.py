"""Train N seeds in compiled chunks into a run directory (its files: `hfojax.runs.files`).

A run stopped at any moment leaves the last complete checkpoint; on resume the
metrics rows after it are dropped, so the run continues to the same numbers as
an uninterrupted one (the chunk function is deterministic given its state).
best.msgpack may be one chunk ahead of the checkpoint; replaying that chunk
selects the same actor again. Each checkpoint is verified when written and when
read (`checksums.CheckedFiles`); a damaged one falls back to the one before. One
process trains a run directory at a time (`files.exclusive`). A run may start as a
branch of another's checkpoint (`Run.start_from`).

Before anything is allocated or compiled, a run that cannot fit in the machine's
memory is refused (`Run.require_memory`); the first chunk says that it
compiles, and for how long. SIGINT or SIGTERM finishes the chunk and checkpoints;
a second one stops at once.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from hfojax.errors import INT32_MAX, RunError, device_errors, require_int
from hfojax.learner import replay
from hfojax.learner.config import Config
from hfojax.learner.train import Learner
from hfojax.runs import config_record, memory, processes, sharding
from hfojax.runs.checkpoints import Checkpoints
from hfojax.runs.checksums import note
from hfojax.runs.config_record import (check_resumable, config_diff, note_platform,
                                       read_config, run_platforms, write_config)
from hfojax.runs.files import (BEST, CHECKPOINT, CONFIG, EVALUATION, METRICS, copy_file,
                               exclusive, remove_stale_temps)
from hfojax.runs.metrics import append_metrics, chunk_rows, first_non_finite, truncate_metrics
from hfojax.runs.progress import progress_line, progress_record
from hfojax.runs.selection import Selection

# After a chunk's checkpoint: (run, iteration, each seed's first goal iteration).
AfterCheckpoint = Callable[["Run", int, np.ndarray], None]


class Run:
    """Chunked training of `seeds` independent seeds of one config, in one vmapped program."""

    def __init__(self, config: Config, run_dir: str, seeds: int, seed: int = 0, devices=1,
                 seed_slice: tuple[int, int] | None = None):
        """`seeds` seeds from base `seed` (seed i: `split(PRNGKey(seed), seeds)[i]`), or of
        them `seed_slice` = (A, B), seeds A to B - 1 alone, to the same numbers as in the
        whole run; over `devices` ("all" or a count; over several processes, see
        `hfojax.runs.processes`)."""
        self.config, self.run_dir = config, run_dir
        self.total_seeds = require_int("seeds", seeds, 1, INT32_MAX)
        self.seed = require_int("seed", seed, 0, 2**32 - 1)  # PRNGKey's
        self.seed_slice = config_record.seed_slice(seed_slice, self.total_seeds)
        self.first_seed = (self.seed_slice or (0,))[0]
        self.checkpoints = Checkpoints(run_dir, config, self.total_seeds, self.seed,
                                       self.seed_slice)
        self.seeds = self.checkpoints.seeds  # the seeds this run trains
        self.files = self.checkpoints.files
        self._shapes, self._programs = None, {}
        self.placement = sharding.Placement(devices, self.seeds, config.n_envs)
        self.learner = Learner(config)
        self._chunk = jax.jit(jax.vmap(self.learner.run, in_axes=(0, None, None)),
                              static_argnums=2, donate_argnums=0)
        self._replay_mean_return = jax.jit(jax.vmap(self.learner.replay_mean_return))
        self.selection = Selection(self.learner, self.checkpoints, self.state_shapes,
                                   self.split, self.placement)

    @classmethod
    def open(cls, run_dir: str, config: Config | None = None, devices=1) -> Run:
        """The Run of an existing run directory, as its config.json describes it (or with
        `config`, which a resume checks against it)."""
        stored, seeds, seed = read_config(run_dir)
        return cls(config or stored, run_dir, seeds, seed, devices,
                   config_record.read_seed_slice(run_dir))

    # --- state and files ----------------------------------------------------
    def split(self, key):
        """`key` split into this run's seeds' keys: rows A to B - 1 of its split into all
        the run's seeds (`seed_slice`), so that a slice draws as the whole run does."""
        return jax.random.split(key, self.total_seeds)[self.first_seed:
                                                       self.first_seed + self.seeds]

    @property
    def mesh(self):
        """The devices' mesh (`sharding.Placement`), None on one device."""
        return self.placement.mesh

    def keys(self):
        return self.split(jax.random.PRNGKey(self.seed))

    def state_shapes(self):
        """ShapeDtypeStructs of every seed's training state (nothing allocated, at any size)."""
        if self._shapes is None:
            self._shapes = jax.eval_shape(lambda: jax.vmap(self.learner.init)(self.keys()))
        return self._shapes

    def require_memory(self) -> None:
        """RunError where the run cannot fit in this machine's memory, before anything is
        allocated or compiled (`memory.require_memory`)."""
        slots = self.placement.slots
        memory.require_memory(memory.memory_parts(self.state_shapes(), self.config, slots),
                              self.config, slots, 1 if self.mesh is None else self.mesh.size)

    def fresh_state(self):
        return self.place(jax.jit(jax.vmap(self.learner.init))(self.keys()))

    def place(self, state):
        """The state on the devices (`sharding.Placement`): by seed, or by environment for
        one seed."""
        return self.placement.place(state)

    def write_config(self, kept: dict | None = None) -> None:
        """config.json of this run (`config_record.write_config`), `kept`'s KEPT_META kept;
        by the writing process alone."""
        if processes.is_writer():
            write_config(self.run_dir, self.config, self.total_seeds, self.seed, kept,
                         self.seed_slice)

    def save(self, state, iteration: int, first_goal) -> None:
        """The checkpoint of `iteration`, gathered from the devices of every process (each
        calls this) and written by one, verified on disk before it replaces the last one."""
        self.checkpoints.save(self.placement.to_host(state), iteration, first_goal)

    def load(self, name: str = CHECKPOINT, log: Callable[[str], None] = note):
        """(state, iteration, first_goal) of the last good checkpoint (or of the checkpoint
        file `name`); RunError if there is none, or it does not fit in memory."""
        if not self.files.exists(name):
            raise RunError(f"{self.run_dir!r} has no checkpoint yet ({name})")
        self.require_memory()
        state, iteration, first_goal = self.checkpoints.load(name, self.state_shapes(), log)
        return self.place(state), iteration, first_goal

    def exploiters(self, model: str = "last",
                   log: Callable[[str], None] = note) -> tuple[dict, int, dict]:
        """Every seed's exploiter actor (leading seed axis) of `model`: "last" (the
        checkpoint's) or "best" (kept by selection); its iteration (the last selection's
        for "best"), and per seed where it came from."""
        if model not in EVALUATION:
            raise RunError(f"model {model!r}: choose one of {sorted(EVALUATION)}")
        if model == "best":
            best = self.selection.load(log)
            return best["actor_params"], int(best["last_iteration"]), {
                "selected_iteration": [int(i) for i in best["iteration"]],
                "selection_success": [float(x) for x in best["success"]],
                "selection_episodes": self.config.select_episodes}
        state, it, first_goal = self.load(log=log)
        return self.selection.policy_params(state), it, {
            "first_goal_iteration": [int(g) for g in first_goal]}

    # --- branching --------------------------------------------------------------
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
            self.selection.copy(best)
        if os.path.exists(os.path.join(source_dir, METRICS)):
            copy_file(os.path.join(source_dir, METRICS), os.path.join(self.run_dir, METRICS))
        truncate_metrics(os.path.join(self.run_dir, METRICS), iteration)
        self.write_config({"branched_from": {"run": source_dir, "iteration": iteration,
                                             "changes": changes,
                                             "platforms": run_platforms(source_dir)}})

    # --- the loop -------------------------------------------------------------
    def train(self, resume: bool = False, log: Callable[[str], None] = print,
              max_chunks: int | None = None, progress: Callable[[dict], None] | None = None,
              after_checkpoint: AfterCheckpoint | None = None) -> int:
        """Train to `config.train_iters`; returns a process exit code.

        After each chunk's checkpoint `after_checkpoint` (where given) gets the run, the
        iteration and each seed's first goal iteration; then `progress` gets the chunk's
        record (`progress_record`; by default `log` gets its `progress_line`). SIGINT /
        SIGTERM finish the current chunk, checkpoint and return 0; a second one raises
        KeyboardInterrupt at once. A non-finite quantity returns 3 before its chunk is
        written, keeping the last good checkpoint. A resume of a run stopped before its
        first checkpoint starts it from its config.json; a start where a checkpoint is is
        refused. Over several processes each calls this; process 0 alone writes, logs and
        holds the directory's lock, and all stop at the same chunk.
        """
        self.require_memory()
        writer = processes.is_writer()
        if not resume:
            os.makedirs(self.run_dir, exist_ok=True)
        if not writer:
            log = progress = lambda *args: None
        progress = progress or (lambda record: log(progress_line(record)))
        lock = exclusive(self.run_dir) if writer else contextlib.nullcontext()
        with lock, device_errors(memory.SIZE_FIELDS):
            if writer:
                remove_stale_temps(self.run_dir, log=log)
            return self._train(resume, log, max_chunks, progress,
                               after_checkpoint or (lambda run, iteration, first_goal: None))

    def _start(self, resume: bool, log: Callable[[str], None]):
        """(state, iteration, first goals, episodes and wall seconds of the metrics rows
        kept, whether a checkpoint was resumed): the last good checkpoint's or a fresh one."""
        c, metrics = self.config, os.path.join(self.run_dir, METRICS)
        writer, held = processes.is_writer(), (self.total_seeds, self.seed, self.seed_slice)
        if resume and not self.files.exists(CHECKPOINT):
            check_resumable(self.run_dir, c, *held)
            log(f"{self.run_dir} has no checkpoint yet (it stopped in its first chunk): "
                f"training it from iteration 0, as its {CONFIG} says")
            resume = False
        elif not resume and self.files.exists(CHECKPOINT):
            raise RunError(f"{self.run_dir} already holds a run ({CHECKPOINT}); resume it, or "
                           f"train into another directory")
        if not resume:
            self.write_config()
            if writer:
                truncate_metrics(metrics, 0)  # rows of a first chunk that reached no checkpoint
            return self.fresh_state(), 0, np.full(self.seeds, -1, np.int64), 0, 0.0, False
        stored, meta = check_resumable(self.run_dir, c, *held)
        state, it, first_goal = self.load(log=log)
        processes.require_same(it, "checkpoints (iterations)")
        if c.train_iters < it:
            raise RunError(f"Config.train_iters = {c.train_iters}: the run is at "
                           f"iteration {it}, it cannot be shortened")
        if not writer:
            return state, it, first_goal, 0, 0.0, True
        earlier = truncate_metrics(metrics, it)  # first: a metrics.csv it refuses changes nothing
        meta = {"platform": None, **meta}  # older runs: platform unknown
        moved = note_platform(self.run_dir, meta, it, log)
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
               progress: Callable[[dict], None], after_checkpoint: AfterCheckpoint) -> int:
        c = self.config
        state, it, first_goal, done, wall_before, resumed = self._start(resume, log)
        best = None
        if c.select_episodes:
            kept = resumed and self.files.exists(BEST)
            best = self.selection.load(log) if kept else self.selection.fresh(state)
        t0, it0, chunks, total_episodes, compiling = time.perf_counter(), it, 0, 0, 0.0
        with _stop_on_signals(log) as stop:
            # every process stops where any was asked to (`processes.any_process`)
            halted = False
            while it < c.train_iters:
                if processes.any_process(stop["signal"] is not None):
                    halted = True
                    break
                n = min(c.chunk_iters, c.train_iters - it)
                program, seconds = self._compiled(state, it, n, log)
                compiling += seconds
                if processes.any_process(stop["signal"] is not None):
                    halted = True
                    break  # stopped while compiling: nothing to checkpoint
                new_state, metrics = program(state, jnp.int32(it))
                metrics = self.placement.to_host(_ready(metrics))
                metrics["replay_mean_return"] = self.placement.to_host(
                    self._replay_mean_return(new_state))
                new_best = best
                if best is not None:
                    new_best, metrics["select_success"] = self.selection.select(new_state,
                                                                                it + n, best)
                bad = first_non_finite(metrics, it)
                if bad:
                    kept = (f"the last good checkpoint (iteration {it}) is kept in {self.run_dir}"
                            if self.files.exists(CHECKPOINT) else
                            f"nothing was checkpointed ({self.run_dir} holds its config only)")
                    log(f"error: non-finite {bad}; stopped, {kept}")
                    return 3
                state, best = new_state, new_best
                rows, first_goal = chunk_rows(metrics, it, n, c, first_goal,
                                              wall_before + time.perf_counter() - t0,
                                              self.first_seed)
                it += n
                chunks += 1
                total_episodes += sum(r["episodes"] for r in rows)
                if processes.is_writer():
                    append_metrics(os.path.join(self.run_dir, METRICS), rows)
                if best is not None:
                    self.selection.save(best)
                self.save(state, it, first_goal)
                after_checkpoint(self, it, first_goal)
                # the rate and ETA count training, not compiling
                progress(progress_record(c, rows, it, it0,
                                         time.perf_counter() - t0 - compiling,
                                         total_episodes, done))
                if max_chunks is not None and chunks >= max_chunks:
                    break
        if halted:
            log(f"stopped at iteration {it}; resume with: hfojax train --resume {self.run_dir}")
        return 0


def replay_read_as(state, rmr: bool):
    """A training state with its replay read as the buffer `rmr` names (`replay.read_as`)."""
    return state.replace(replay=replay.read_as(state.replay, rmr))


@contextlib.contextmanager
def _stop_on_signals(log: Callable[[str], None]):
    """SIGINT and SIGTERM handled while it is held: the first sets the yielded dict's
    "signal" (the loop finishes its chunk and checkpoints), a second raises
    KeyboardInterrupt at once (the chunk lost). The old handlers are put back after."""
    stop = {"signal": None}

    def handler(signum, _frame):
        if stop["signal"] is not None:
            raise KeyboardInterrupt  # a second signal: at once, the chunk lost
        stop["signal"] = signum
        log(f"{signal.Signals(signum).name}: finishing the current chunk, then checkpointing "
            f"(again: stop at once, without this chunk)")

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)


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
