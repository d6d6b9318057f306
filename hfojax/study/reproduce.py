"""`hfojax reproduce`: the study of the paper's Table 1, trained, tested and reported.

Each agent of Table 1 (binary reward: DDPG, DDPG + CE, DDPG + CE + RMR) and
DDPG with the hand-crafted reward is trained for `rounds` rounds (independent
seeds, one vmapped program per agent), then each round's exploiter plays
`episodes` greedy test episodes; with `select_episodes` > 0 the best exploiter
that selection kept plays the same test episodes too (the reference code's
protocol). On a CPU `jobs` agents train at a time, each in a worker process
pinned to its share of the cores, which reports its progress to this process
as JSON records. DDPG + CE starts at DDPG + CE + RMR's FIFO prefix, the first
iterations of CE + RMR's run, in which RMR has kept no memory and its replay is
exactly FIFO's (`hfojax.study.fifo_prefix`): up to there the two are one computation,
so CE trains only the rest. The report (`hfojax.study.report`): `table1.md`,
`table1.json` and three figures under the output directory.
"""

from __future__ import annotations

import heapq
import json
import os
import queue
import subprocess
import sys
import threading
import time

import numpy as np

from hfojax.learner.config import departures, make_config, require_overrides
from hfojax.errors import REFUSALS, RunError, require_int
from hfojax.study.fifo_prefix import (fifo_prefix_pair, fifo_prefix_reach, read_fifo_prefix,
                                remove_fifo_prefix)
from hfojax.study.report import LABELS, PAPER_TABLE1, read_metrics, tested, write_report
from hfojax.runs.files import (CHECKPOINT, EVALUATION, EXTENDABLE, FIFO_PREFIX, METRICS,
                              branched_at, config_diff, copy_file, holds_run, read_config,
                              read_metrics_rows, run_file_names, run_platforms)
from hfojax.runs.sharding import select_devices
from hfojax.runs.run import Run, evaluate_run, fmt_time, progress_line

# An agent without CE costs about half as much per iteration as one with it (no predictor,
# no explorer): 57 against 109 ms for 5 vmapped rounds at `long` on one core (benchmarks/RESULTS.md).
COST_WITHOUT_CE = 0.5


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
        run = Run.from_fifo_prefix(fifo_prefix_of, config, run_dir, devices)
        remove_fifo_prefix(fifo_prefix_of)  # final: CE + RMR writes it no more
        log(f"   starts at iteration {branched_at(run_dir)} of {fifo_prefix_of}: up to there "
            f"{LABELS[agent]} and {LABELS['ce-rmr']} are one computation (RMR has kept no "
            f"memory yet)")
    else:
        run = Run(config, run_dir, rounds, seed=0, devices=devices,
                          keep_fifo_prefix=keep_fifo_prefix)
    return run.train(resume=os.path.exists(os.path.join(run_dir, CHECKPOINT)), log=log,
                     progress=progress)


def share_fifo_prefix(configs: dict) -> bool:
    """Whether CE can start at CE + RMR's FIFO prefix (`Run.from_fifo_prefix`):
    both are in the study, with the binary reward, and their configs differ in RMR alone."""
    return {"ce", "ce-rmr"} <= set(configs) and fifo_prefix_pair(configs["ce-rmr"], configs["ce"])


class StudyClock:
    """The ETA of all the agents' training, from the running agents' progress records.

    Running agents end at their own ETAs; waiting ones then take the freed workers in
    turn, each for its `costs` (iterations, times COST_WITHOUT_CE without CE) at the
    running agents' seconds per unit of cost still to go, less the share `head_start`
    says is done before it starts (in its own run, or CE's FIFO prefix). Given once every
    running agent has reported.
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
    code = "import sys; from hfojax.study.reproduce import train_worker; sys.exit(train_worker(sys.argv[1]))"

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


def _fifo_prefix_ready(task: dict, active: set[str]) -> bool:
    """CE waits for CE + RMR's FIFO prefix to be final, or for CE + RMR to end."""
    source = task.get("fifo_prefix_of")
    return not source or "ce-rmr" not in active or read_fifo_prefix(source)["final"]


def _check_finished(metrics: dict[int, list[dict]], agent: str, train_iters: int) -> None:
    done = max((int(r["iteration"]) for rows in metrics.values() for r in rows), default=0)
    if done < train_iters:
        raise RunError(f"training {agent} stopped at iteration {done} of {train_iters}; "
                       f"run the same command again to resume")


def extend_runs(source: str, out: str, configs: dict, rounds: int, log=print) -> dict[str, int]:
    """Each agent's run in the study `source`, of the same learner with fewer iterations
    (`quick` for `long`: configs that differ in EXTENDABLE alone), as the start of its run
    in `out`, which then trains only the rest: the same numbers as training it from
    iteration 0 (`Run.check_resumable`). Checkpoint files are hard-linked (a new
    one replaces them by rename), the others copied, its test results left. An agent
    whose run in `out` exists is left as it is. The iteration each agent goes on from."""
    start = {}
    for agent, config in configs.items():
        src, dst = os.path.join(source, agent), os.path.join(out, agent)
        if holds_run(dst):
            continue
        if not os.path.exists(os.path.join(src, CHECKPOINT)):
            raise RunError(f"--extend {source}: {src} holds no trained run of {agent}")
        stored, seeds, _ = read_config(src)
        diff = config_diff(stored, config, ignore=EXTENDABLE)
        if seeds != rounds:
            diff.append(f"rounds: {seeds} -> {rounds}")
        if diff or stored.train_iters > config.train_iters:
            raise RunError(f"--extend {source}: {src} is not a shorter run of this study's "
                           f"{agent} ({'; '.join(diff) or 'train_iters: ' + str(stored.train_iters)})")
        os.makedirs(dst)
        for name in sorted(run_file_names() - set(EVALUATION.values())):
            if not os.path.exists(os.path.join(src, name)):
                continue
            if name.endswith(".msgpack"):
                os.link(os.path.join(src, name), os.path.join(dst, name))
            else:
                copy_file(os.path.join(src, name), os.path.join(dst, name))
        start[agent] = _iterations_trained(dst)
        log(f"[{agent}] goes on from iteration {start[agent]} of {src}")
    return start


def _iterations_trained(run_dir: str) -> int:
    """The last iteration in a run's metrics.csv (0 where it has none yet)."""
    path = os.path.join(run_dir, METRICS)
    rows = read_metrics_rows(path) if os.path.exists(path) else []
    return max((int(r["iteration"]) for r in rows), default=0)


def reproduce(preset: str, out: str, rounds: int = 5, episodes: int = 1000,
              agents=("ddpg", "ce", "ce-rmr", "ddpg-shaped"), overrides=None,
              log=print, devices=1, jobs: int = 1, extend: str | None = None) -> dict:
    """Train every agent (`jobs` > 1: that many at a time, in worker processes),
    then test each round and write Table 1 and the figures. `extend`: a finished
    shorter study of the same learner that each agent's run goes on from (`extend_runs`)."""
    for name, value in (("rounds", rounds), ("episodes", episodes), ("jobs", jobs)):
        require_int(name, value, 1)  # before anything is written
    overrides = require_overrides(overrides or {})
    select_devices(devices)  # here, not in each worker
    configs = {a: make_config(preset, a, **overrides) for a in agents}
    os.makedirs(out, exist_ok=True)
    extended = extend_runs(extend, out, configs, rounds, log) if extend else {}
    tasks = [dict(preset=preset, agent=a, overrides=overrides, run_dir=os.path.join(out, a),
                  rounds=rounds, devices=devices) for a in agents]
    by_agent = {t["agent"]: t for t in tasks}
    if share_fifo_prefix(configs):  # CE starts where CE + RMR's replay stops being FIFO's
        by_agent["ce-rmr"]["keep_fifo_prefix"] = True
        by_agent["ce"]["fifo_prefix_of"] = by_agent["ce-rmr"]["run_dir"]
    start = time.perf_counter()
    # The costliest agents first, so that the others fill the workers after; CE, which may
    # start at CE + RMR's FIFO prefix, after CE + RMR (in workers: once its prefix is final).
    order = sorted(tasks, key=lambda t: (not configs[t["agent"]].curiosity,
                                         "fifo_prefix_of" in t))

    trained = {a: _iterations_trained(by_agent[a]["run_dir"]) for a in agents}

    def head_start(agent):  # the share of an agent's iterations done before it starts: in
        # its own run (a resume, --extend) or, for CE, in CE + RMR's FIFO prefix
        source = by_agent[agent].get("fifo_prefix_of")
        prefix = fifo_prefix_reach(read_fifo_prefix(source), configs["ce-rmr"]) if source else 0
        return max(trained[agent], prefix) / configs[agent].train_iters

    clock = StudyClock({t["agent"]: configs[t["agent"]].train_iters
                        * (1.0 if configs[t["agent"]].curiosity else COST_WITHOUT_CE)
                        for t in order}, len(cpu_groups(jobs)), head_start)
    if jobs > 1:
        train_in_workers(jobs, order, clock, log, ready=_fifo_prefix_ready)
    else:
        for task in order:
            clock.start(task["agent"])
            code = train_agent(**task, log=log, progress=lambda r: log(clock.line(r)))
            clock.finish(task["agent"])
            if code != 0:
                raise RunError(f"training {task['agent']} stopped with exit code {code}")
    results = {}
    for task in tasks:
        agent, run_dir = task["agent"], task["run_dir"]
        config = configs[agent]
        metrics = read_metrics(run_dir)
        _check_finished(metrics, agent, config.train_iters)
        evaluation = evaluate_run(run_dir, episodes)
        rates = evaluation["success_rate"]
        results[agent] = {
            "label": LABELS[agent], **tested(evaluation),
            "paper": PAPER_TABLE1.get(agent),
            "paper_mean": float(np.mean(PAPER_TABLE1[agent])) if agent in PAPER_TABLE1 else None,
            "first_goal_iteration": evaluation["first_goal_iteration"],
            "training_goals": _training_goals(metrics),
            "train_env_steps": config.train_iters * config.n_envs,
            "train_wall_s": _train_wall_s(metrics),
            "train_platforms": run_platforms(run_dir),
            "fifo_prefix_iterations": _fifo_prefix_iterations(task),
        }
        if config.select_episodes:
            best = evaluate_run(run_dir, episodes, model="best")
            results[agent]["best"] = {
                **tested(best), "selected_iteration": best["selected_iteration"],
                "selection_success": best["selection_success"],
                "selection_episodes": best["selection_episodes"]}
        log(f"   success per round {np.round(rates, 3).tolist()}  mean {np.mean(rates):.3f}"
            + (f"; best kept {np.round(results[agent]['best']['success_rate'], 3).tolist()}  "
               f"mean {results[agent]['best']['mean']:.3f}" if config.select_episodes else "")
            + f"  ({time.perf_counter() - start:.0f} s so far)")
    wall = time.perf_counter() - start
    summary = {"preset": preset, "rounds": rounds, "test_episodes": episodes,
               "wall_s": round(wall, 1), "agents": results,
               "extends": {"study": extend, "iterations": extended} if extend else None,
               "departures": {a: [list(d) for d in departures(c)] for a, c in configs.items()}}
    write_report(out, summary, agents)
    log(f"wrote {out}/table1.md, table1.json and figures in {wall / 60:.1f} min")
    return summary


def _fifo_prefix_iterations(task: dict) -> int:
    """The iterations CE took from CE + RMR's FIFO prefix (0: it trained alone)."""
    return branched_at(task["run_dir"]) if task.get("fifo_prefix_of") else 0


def _training_goals(metrics: dict[int, list[dict]]) -> list[int]:
    """Each round's goals in training episodes (metrics.csv's goals, summed over chunks)."""
    return [sum(int(r["goals"]) for r in metrics[s]) for s in sorted(metrics)]


def _train_wall_s(metrics: dict[int, list[dict]]) -> float:
    """The run's training time in seconds, summed over its resumes (metrics.csv's wall_s)."""
    return max(float(rows[-1]["wall_s"]) for rows in metrics.values())
