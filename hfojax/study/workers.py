"""The study's agents trained: one (`train_agent`), or `jobs` at a time, each in a worker
process pinned to its share of the CPUs that reports its progress as JSON records
(`train_in_workers`), and the ETA of all the training (`StudyClock`)."""

from __future__ import annotations

import heapq
import json
import os
import queue
import subprocess
import sys
import threading

from hfojax.errors import REFUSALS, RunError
from hfojax.learner.presets import make_config
from hfojax.runs.config_record import branched_at
from hfojax.runs.files import CHECKPOINT, holds_run
from hfojax.runs.progress import fmt_time, progress_line
from hfojax.runs.run import Run
from hfojax.study.fifo_prefix import (FIFO_PREFIX, fifo_prefix_keeper, remove_fifo_prefix,
                                      start_from_fifo_prefix)
from hfojax.study.report import LABELS


def train_agent(preset: str, agent: str, overrides: dict, run_dir: str, rounds: int,
                devices=1, cpus=None, keep_fifo_prefix=False, fifo_prefix_of=None,
                log=print, progress=None) -> int:
    """Train (or resume) one agent's `rounds` seeds into `run_dir`; an exit code.

    `cpus`: pin this process to those CPU numbers first (a `jobs` worker).
    `keep_fifo_prefix`: CE + RMR keeps its FIFO prefix; `fifo_prefix_of`: CE's fresh run
    starts at the one kept in that run directory, if there is one. `progress`: gets each
    chunk's record (`Run.train`).
    """
    if cpus is not None:
        os.sched_setaffinity(0, cpus)
    config = make_config(preset, agent, **overrides)
    log(f"== {LABELS[agent]}: {rounds} rounds, {config.train_iters} iterations x "
        f"{config.n_envs} episodes in parallel, 1 update per "
        f"{1 / config.update_to_data:.0f} transitions")
    if (fifo_prefix_of and not holds_run(run_dir)
            and os.path.exists(os.path.join(fifo_prefix_of, FIFO_PREFIX))):
        run = start_from_fifo_prefix(fifo_prefix_of, config, run_dir, devices)
        remove_fifo_prefix(fifo_prefix_of)  # final: CE + RMR writes it no more
        log(f"   starts at iteration {branched_at(run_dir)} of {fifo_prefix_of}: up to there "
            f"{LABELS[agent]} and {LABELS['ce-rmr']} are one computation (RMR has kept no "
            f"memory yet)")
    else:
        run = Run(config, run_dir, rounds, seed=0, devices=devices)
    return run.train(resume=os.path.exists(os.path.join(run_dir, CHECKPOINT)), log=log,
                     progress=progress,
                     after_checkpoint=fifo_prefix_keeper(run, log) if keep_fifo_prefix else None)


class StudyClock:
    """The ETA of all the agents' training, from the running agents' progress records.

    Running agents end at their own ETAs; waiting ones then take the freed workers in
    turn, each for its `costs` (`reproduce`'s: iterations, times COST_WITHOUT_CE without
    CE) at the running agents' seconds per unit of cost still to go, less the share
    `head_start` says is done before it starts (in its own run, or CE's FIFO prefix).
    Given once every running agent has reported.
    """

    def __init__(self, costs: dict[str, float], workers: int, head_start=lambda agent: 0.0):
        self.costs, self.workers, self.head_start = costs, workers, head_start
        self.waiting, self.left = list(costs), {}  # left: running agent -> (s, cost) to go

    def start(self, agent: str) -> None:
        self.waiting.remove(agent)
        self.left[agent] = None

    def finish(self, agent: str) -> None:
        self.left.pop(agent)

    def eta(self, record: dict) -> float | None:
        """Seconds until all the training ends, after `record` (None until every running
        agent has reported, or with one agent)."""
        agent = record["agent"]
        if len(self.costs) < 2 or agent not in self.left:
            return None
        done = record["iteration"] / record["total"]
        self.left[agent] = (record["eta_s"], self.costs[agent] * (1 - done))
        if None in self.left.values():
            return None
        seconds, cost = (sum(v) for v in zip(*self.left.values()))
        per_cost = seconds / max(cost, 1e-9)
        ends = [s for s, _ in self.left.values()] + [0.0] * (self.workers - len(self.left))
        heapq.heapify(ends)
        for waiting in self.waiting:
            cost = self.costs[waiting] * (1.0 - self.head_start(waiting))
            heapq.heappush(ends, heapq.heappop(ends) + cost * per_cost)
        return max(ends)

    def line(self, record: dict) -> str:
        """The record's progress line, with all the training's ETA where known."""
        eta = self.eta(record)
        text = progress_line(record)
        return text if eta is None else f"{text}  (all training: ETA {fmt_time(eta)})"


def train_worker(task: str) -> int:
    """A `jobs` worker: `train_agent` of the JSON `task`, each output line a JSON record
    ({"line": text} or {"progress": record}); a refusal (`errors.REFUSALS`) is one line
    and exit code 2, as in the CLI, not a traceback."""
    def emit(kind, value):
        print(json.dumps({kind: value}), flush=True)

    try:
        return train_agent(**json.loads(task), log=lambda line: emit("line", line),
                           progress=lambda record: emit("progress", record))
    except REFUSALS as exc:
        emit("line", f"error: {exc}")
        return 2


def _pump(stream, agent: str, records: queue.Queue) -> None:
    """Queue a worker's records; a line that is not one (a library's print) as text."""
    for raw in stream:
        try:
            record = json.loads(raw)
        except json.JSONDecodeError:
            record = None
        if not isinstance(record, dict) or len(record) != 1 or \
                not {"line", "progress"} >= set(record):
            record = {"line": raw.rstrip()}
        records.put((agent, record))


def cpu_groups(jobs: int) -> list[list[int]]:
    """This process's CPUs dealt into `jobs` groups (fewer where it has fewer CPUs)."""
    cpus = sorted(os.sched_getaffinity(0))
    return [cpus[k::jobs] for k in range(min(jobs, len(cpus)))]


def _text(agent: str, record: dict, clock: StudyClock) -> str:
    if "progress" in record:
        return clock.line(record["progress"])
    line = record["line"]
    return line if line.startswith(f"[{agent}]") else f"[{agent}] {line}"


def train_in_workers(jobs: int, tasks: list[dict], clock: StudyClock, log=print,
                     ready=lambda task, active: True) -> None:
    """Run `train_agent(**task)` for every task in its own process, `jobs` at a
    time, each pinned to its own share of this process's CPUs; their lines and progress
    are logged with the agent's name in front. A free worker takes the first pending task
    that is `ready(task, active)` (`active`: the agents pending or running).

    Small networks use only part of XLA's CPU thread pool, so on 2 cores two
    one-core processes train two agents faster than one process trains them in
    turn (benchmarks/RESULTS.md, "Agents in parallel").
    """
    free = cpu_groups(jobs)
    pending, running, records = list(tasks), {}, queue.Queue()
    code = "import sys; from hfojax.study.workers import train_worker; sys.exit(train_worker(sys.argv[1]))"

    def relay(timeout: float = 0.5) -> None:
        """Log the workers' next record, if one comes within `timeout` seconds."""
        try:
            log(_text(*records.get(timeout=timeout), clock))
        except queue.Empty:
            pass

    try:
        while pending or running:
            while free and (now := [t for t in pending if ready(t, _active(pending, running))]):
                task, group = now[0], free.pop(0)
                pending.remove(task)
                proc = subprocess.Popen([sys.executable, "-c", code,
                                         json.dumps({**task, "cpus": group})],
                                        stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                        text=True, bufsize=1)
                pump = threading.Thread(target=_pump, args=(proc.stdout, task["agent"], records),
                                        daemon=True)
                pump.start()
                running[proc] = (task["agent"], group, pump)
                clock.start(task["agent"])
            relay()
            for proc in [p for p in running if p.poll() is not None]:
                agent, group, pump = running.pop(proc)
                pump.join()
                while not records.empty():
                    log(_text(*records.get(), clock))
                clock.finish(agent)
                if proc.returncode != 0:
                    raise RunError(f"training {agent} stopped with exit code {proc.returncode}")
                free.append(group)
    except KeyboardInterrupt:
        raise RunError("interrupted: the workers checkpointed their last chunk; run the "
                       "same command again to resume") from None
    finally:
        for proc in running:  # an error or Ctrl-C: SIGTERM, so the others checkpoint and stop
            proc.terminate()
        if running:
            log("stopping: each running agent finishes its chunk and checkpoints")
        # their records until they exit: the chunk they finish can take minutes
        while any(pump.is_alive() for _, _, pump in running.values()) or not records.empty():
            relay()
        for proc in running:
            proc.wait()


def _active(pending: list[dict], running: dict) -> set[str]:
    return {t["agent"] for t in pending} | {agent for agent, _, _ in running.values()}
