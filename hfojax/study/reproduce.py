"""`hfojax reproduce`: the study of the paper's Table 1, trained, tested and reported.

Each agent of Table 1 (binary reward: DDPG, DDPG + CE, DDPG + CE + RMR) and
DDPG with the hand-crafted reward is trained for `rounds` rounds (independent
seeds, one vmapped program per agent), then each round's exploiter plays
`episodes` greedy test episodes; with `select_episodes` > 0 the best exploiter
that selection kept plays the same test episodes too (the reference code's
protocol). On a CPU `jobs` agents train at a time, each in a worker process
pinned to its share of the cores (`hfojax.study.workers`). DDPG + CE starts at
DDPG + CE + RMR's FIFO prefix, the first iterations of CE + RMR's run, in which RMR
has kept no memory and its replay is exactly FIFO's (`hfojax.study.fifo_prefix`): up
to there the two are one computation, so CE trains only the rest. The report
(`hfojax.study.report`): `table1.md`, `table1.json` and three figures under the output
directory.
"""

from __future__ import annotations

import os
import time

import jax
import numpy as np

from hfojax.errors import RunError, require_int
from hfojax.learner.presets import departures, make_config, require_overrides
from hfojax.runs.config_record import (EXTENDABLE, branched_at, config_diff, read_config,
                                       run_platforms)
from hfojax.runs.evaluation import evaluate_run
from hfojax.runs.files import (CHECKPOINT, EVALUATION, METRICS, copy_file, holds_run,
                               run_file_names)
from hfojax.runs.metrics import read_metrics_rows
from hfojax.runs.run import Run
from hfojax.runs.sharding import select_devices
from hfojax.study.fifo_prefix import (FIFO_PREFIX_FILES, fifo_prefix_reach, fifo_prefix_ready,
                                      read_fifo_prefix, share_fifo_prefix)
from hfojax.study.report import (LABELS, PAPER_TABLE1, read_metrics, rmr_against_fifo, tested,
                                 write_report)
from hfojax.study.workers import StudyClock, cpu_groups, train_agent, train_in_workers

# An agent without CE costs about half as much per iteration as one with it (no predictor,
# no explorer): 57 against 109 ms for 5 vmapped rounds at `long` on one core (benchmarks/RESULTS.md).
COST_WITHOUT_CE = 0.5
# The selection success whose first reach the report gives per round: the paper's
# "converges faster", FIFO (CE) against RMR (CE + RMR).
SELECT_BAR = 0.5


def _check_finished(metrics: dict[int, list[dict]], agent: str, train_iters: int) -> None:
    done = max((int(r["iteration"]) for rows in metrics.values() for r in rows), default=0)
    if done < train_iters:
        raise RunError(f"training {agent} stopped at iteration {done} of {train_iters}; "
                       f"run the same command again to resume")


def extend_runs(source: str, out: str, configs: dict, rounds: int, log=print) -> dict[str, int]:
    """Each agent's run in the study `source`, of the same learner with fewer iterations
    (`quick` for `long`: configs that differ in EXTENDABLE alone), as the start of its run
    in `out`, which then trains only the rest: the same numbers as training it from
    iteration 0 (`config_record.check_resumable`). Checkpoint files are hard-linked (a new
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
        for name in sorted((run_file_names() | FIFO_PREFIX_FILES) - set(EVALUATION.values())):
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
        train_in_workers(jobs, order, clock, log, ready=fifo_prefix_ready)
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
            "first_select_iteration": _first_select_iteration(metrics),
            "replay_positive_share": replay_positive_share(run_dir),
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
               "rmr_against_fifo": rmr_against_fifo(results),
               "departures": {a: [list(d) for d in departures(c)] for a, c in configs.items()}}
    write_report(out, summary, agents)
    log(f"wrote {out}/table1.md, table1.json and figures in {wall / 60:.1f} min")
    return summary


def _fifo_prefix_iterations(task: dict) -> int:
    """The iterations CE took from CE + RMR's FIFO prefix (0: it trained alone)."""
    return branched_at(task["run_dir"]) if task.get("fifo_prefix_of") else 0


def _first_select_iteration(metrics: dict[int, list[dict]],
                            bar: float = SELECT_BAR) -> list[int | None]:
    """Each round's first iteration whose selection success (metrics.csv's select_success,
    after each chunk) reaches `bar`; None where none did (or no selection ran)."""
    return [next((int(r["iteration"]) for r in metrics[s]
                  if r["select_success"] not in ("", None) and float(r["select_success"]) >= bar),
                 None) for s in sorted(metrics)]


def replay_positive_share(run_dir: str) -> list[float | None]:
    """Each round's share of positive-return memories (mc_return > 0) over the memories its
    ring stores at the run's last checkpoint (`Learner.replay_positives`; None where it
    stores none)."""
    run = Run.open(run_dir)
    state, _, _ = run.load()
    positives, sizes = jax.device_get(jax.jit(jax.vmap(run.learner.replay_positives))(state))
    return [round(int(p) / int(n), 4) if n else None for p, n in zip(positives, sizes)]


def _training_goals(metrics: dict[int, list[dict]]) -> list[int]:
    """Each round's goals in training episodes (metrics.csv's goals, summed over chunks)."""
    return [sum(int(r["goals"]) for r in metrics[s]) for s in sorted(metrics)]


def _train_wall_s(metrics: dict[int, list[dict]]) -> float:
    """The run's training time in seconds, summed over its resumes (metrics.csv's wall_s)."""
    return max(float(rows[-1]["wall_s"]) for rows in metrics.values())
