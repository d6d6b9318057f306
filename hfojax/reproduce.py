"""`hfojax reproduce`: the paper's study, Table 1 and the figures.

Each agent of Table 1 (binary reward: DDPG, DDPG + CE, DDPG + CE + RMR) and
DDPG with the hand-crafted reward is trained for `rounds` rounds (independent
seeds, one vmapped program per agent), then each round's exploiter plays
`episodes` greedy test episodes; with `select_episodes` > 0 (the `quick`
preset) the best exploiter that selection kept plays the same test episodes
too (the reference code's protocol). DDPG + CE starts at DDPG + CE + RMR's FIFO prefix
where the two differ in RMR alone (`share_fifo_prefix`, `Run.from_fifo_prefix`): they are
one computation until RMR first keeps a memory (then CE + RMR's copy of the prefix is
removed, `remove_fifo_prefix`). Writes, under the output directory, one run
directory per agent, `table1.md`, `table1.json`, and the figures
`fig4_reward.png`, `fig5_curiosity.png` and `success_rate.png`.
"""

from __future__ import annotations

import heapq
import json
import os
import queue
import re
import subprocess
import sys
import threading
import time

import numpy as np

from hfojax.config import departures, make_config, require_overrides
from hfojax.errors import REFUSALS, RunError, require_int
from hfojax.fifo_prefix import (fifo_prefix_pair, fifo_prefix_reach, read_fifo_prefix,
                                remove_fifo_prefix)
from hfojax.rundir import (CHECKPOINT, FIFO_PREFIX, METRICS, branched_at, holds_run,
                           read_metrics_rows, run_platforms)
from hfojax.runner import Run, evaluate_run, fmt_time, parse_time
from hfojax.sharding import select_devices

# Table 1 of the paper: success rate of the 5 rounds, 1000 test episodes each.
PAPER_TABLE1 = {
    "ddpg": [0.0, 0.0, 0.0, 0.0, 0.0],
    "ce": [0.978, 0.977, 0.917, 0.867, 0.858],
    "ce-rmr": [0.989, 0.988, 0.986, 0.964, 0.963],
}
# Hausknecht and Stone 2016 (hand-crafted reward): 0.80-1.00 scoring, 104-119 steps.
PAPER_SHAPED = "0.80-1.00 (Hausknecht and Stone 2016)"
LABELS = {"ddpg": "DDPG", "ce": "DDPG + CE", "ce-rmr": "DDPG + CE + RMR",
          "ce-rnd-rmr": "DDPG + CE (RND novelty) + RMR", "ddpg-shaped": "DDPG, hand-crafted reward",
          "ddpg-scripted": "DDPG, scripted explorer (a diagnosis)"}

# An agent without CE costs about half as much per iteration as one with it (no predictor,
# no explorer): 62 against 131 ms for 5 vmapped rounds on one core (RESULTS.md).
COST_WITHOUT_CE = 0.5
_PROGRESS = re.compile(r"^\[(?P<agent>[\w-]+)\] it (?P<it>\d+)/(?P<total>\d+) .* ETA (?P<eta>\S+)$")


def read_metrics(run_dir: str) -> dict[int, list[dict]]:
    """metrics.csv rows by seed."""
    by_seed: dict[int, list[dict]] = {}
    for row in read_metrics_rows(os.path.join(run_dir, METRICS)):
        by_seed.setdefault(int(row["seed"]), []).append(row)
    return by_seed


def _series(rows_by_seed, column):
    """[seeds, chunks] array of a column, and the iterations."""
    seeds = sorted(rows_by_seed)
    n = min(len(rows_by_seed[s]) for s in seeds)
    values = np.array([[float(r[column] or "nan") for r in rows_by_seed[s][:n]] for s in seeds])
    x = np.array([int(r["env_steps"]) for r in rows_by_seed[seeds[0]][:n]])
    return x, values


def train_agent(preset: str, agent: str, overrides: dict, run_dir: str, rounds: int,
                devices=1, cpus=None, keep_fifo_prefix=False, fifo_prefix_of=None,
                log=print) -> int:
    """Train (or resume) one agent's `rounds` seeds into `run_dir`; an exit code.

    `cpus`: pin this process to those CPU numbers first (a `jobs` worker).
    `keep_fifo_prefix`: CE + RMR keeps its FIFO prefix (`Run`); `fifo_prefix_of`: CE's
    fresh run starts at the one kept in that run directory, if there is one.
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
    return run.train(resume=os.path.exists(os.path.join(run_dir, CHECKPOINT)), log=log)


def share_fifo_prefix(configs: dict) -> bool:
    """Whether CE can start at CE + RMR's FIFO prefix (`Run.from_fifo_prefix`): both are in
    the study, with the binary reward, and their configs differ in RMR alone."""
    return {"ce", "ce-rmr"} <= set(configs) and fifo_prefix_pair(configs["ce-rmr"], configs["ce"])


class StudyClock:
    """The ETA of all the agents' training, appended to each agent's progress line.

    Running agents end at their own ETAs; waiting ones then take the freed workers in
    turn, each for its `costs` (iterations, times COST_WITHOUT_CE without CE) at the
    running agents' seconds per unit of cost still to go, less the share `head_start`
    says is done before it starts (CE's FIFO prefix). Shown once every running agent has
    reported.
    """

    def __init__(self, costs: dict[str, float], workers: int, head_start=lambda agent: 0.0):
        self.costs, self.workers, self.head_start = costs, workers, head_start
        self.waiting, self.left = list(costs), {}  # left: running agent -> (s, cost) to go

    def start(self, agent: str) -> None:
        self.waiting.remove(agent)
        self.left[agent] = None

    def finish(self, agent: str) -> None:
        self.left.pop(agent)

    def annotate(self, line: str) -> str:
        m = _PROGRESS.match(line)
        if len(self.costs) < 2 or not m or m["agent"] not in self.left:
            return line
        done = int(m["it"]) / int(m["total"])
        self.left[m["agent"]] = (parse_time(m["eta"]), self.costs[m["agent"]] * (1 - done))
        if None in self.left.values():
            return line
        seconds, cost = (sum(v) for v in zip(*self.left.values()))
        per_cost = seconds / max(cost, 1e-9)
        ends = [s for s, _ in self.left.values()] + [0.0] * (self.workers - len(self.left))
        heapq.heapify(ends)
        for agent in self.waiting:
            cost = self.costs[agent] * (1.0 - self.head_start(agent))
            heapq.heappush(ends, heapq.heappop(ends) + cost * per_cost)
        return f"{line}  (all training: ETA {fmt_time(max(ends))})"


def train_worker(task: str) -> int:
    """A `jobs` worker: `train_agent` of the JSON `task`; a refusal (`errors.REFUSALS`)
    is one line and exit code 2, as in the CLI, not a traceback."""
    try:
        return train_agent(**json.loads(task))
    except REFUSALS as exc:
        print(f"error: {exc}", flush=True)
        return 2


def _pump(stream, agent: str, lines: queue.Queue) -> None:
    """Queue a worker's lines, each named by its agent (progress lines already are)."""
    for line in stream:
        line = line.rstrip()
        lines.put(line if line.startswith(f"[{agent}]") else f"[{agent}] {line}")


def cpu_groups(jobs: int) -> list[list[int]]:
    """This process's CPUs dealt into `jobs` groups (fewer where it has fewer CPUs)."""
    cpus = sorted(os.sched_getaffinity(0))
    return [cpus[k::jobs] for k in range(min(jobs, len(cpus)))]


def train_in_workers(jobs: int, tasks: list[dict], clock: StudyClock, log=print,
                     ready=lambda task, active: True) -> None:
    """Run `train_agent(**task)` for every task in its own process, `jobs` at a
    time, each pinned to its own share of this process's CPUs; their progress
    lines are logged with the agent's name in front. A free worker takes the first
    pending task that is `ready(task, active)` (`active`: the agents pending or running).

    Small networks use only part of XLA's CPU thread pool, so on 2 cores two
    one-core processes train two agents faster than one process trains them in
    turn (benchmarks/RESULTS.md, "Agents in parallel").
    """
    free = cpu_groups(jobs)
    pending, running, lines = list(tasks), {}, queue.Queue()
    code = "import sys; from hfojax.reproduce import train_worker; sys.exit(train_worker(sys.argv[1]))"

    def relay(timeout: float = 0.5) -> None:
        """Log the workers' next line, if one comes within `timeout` seconds."""
        try:
            log(clock.annotate(lines.get(timeout=timeout)))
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
                pump = threading.Thread(target=_pump, args=(proc.stdout, task["agent"], lines),
                                        daemon=True)
                pump.start()
                running[proc] = (task["agent"], group, pump)
                clock.start(task["agent"])
            relay()
            for proc in [p for p in running if p.poll() is not None]:
                agent, group, pump = running.pop(proc)
                pump.join()
                while not lines.empty():
                    log(clock.annotate(lines.get()))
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
        # their lines until they exit: the chunk they finish can take minutes
        while any(pump.is_alive() for _, _, pump in running.values()) or not lines.empty():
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


def reproduce(preset: str, out: str, rounds: int = 5, episodes: int = 1000,
              agents=("ddpg", "ce", "ce-rmr", "ddpg-shaped"), overrides=None,
              log=print, devices=1, jobs: int = 1) -> dict:
    """Train every agent (`jobs` > 1: that many at a time, in worker processes),
    then test each round and write Table 1 and the figures."""
    for name, value in (("rounds", rounds), ("episodes", episodes), ("jobs", jobs)):
        require_int(name, value, 1)  # before anything is written
    overrides = require_overrides(overrides or {})
    select_devices(devices)  # here, not in each worker
    configs = {a: make_config(preset, a, **overrides) for a in agents}
    os.makedirs(out, exist_ok=True)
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

    def head_start(agent):  # the share of CE's iterations that CE + RMR's prefix will reach
        source = by_agent[agent].get("fifo_prefix_of")
        return (fifo_prefix_reach(read_fifo_prefix(source), configs["ce-rmr"])
                / configs[agent].train_iters if source else 0.0)

    clock = StudyClock({t["agent"]: configs[t["agent"]].train_iters
                        * (1.0 if configs[t["agent"]].curiosity else COST_WITHOUT_CE)
                        for t in order}, len(cpu_groups(jobs)), head_start)
    if jobs > 1:
        train_in_workers(jobs, order, clock, log, ready=_fifo_prefix_ready)
    else:
        for task in order:
            clock.start(task["agent"])
            code = train_agent(**task, log=lambda line: log(clock.annotate(line)))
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
            "label": LABELS[agent], **_tested(evaluation),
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
                **_tested(best), "selected_iteration": best["selected_iteration"],
                "selection_success": best["selection_success"],
                "selection_episodes": best["selection_episodes"]}
        log(f"   success per round {np.round(rates, 3).tolist()}  mean {np.mean(rates):.3f}"
            + (f"; best kept {np.round(results[agent]['best']['success_rate'], 3).tolist()}  "
               f"mean {results[agent]['best']['mean']:.3f}" if config.select_episodes else "")
            + f"  ({time.perf_counter() - start:.0f} s so far)")
    wall = time.perf_counter() - start
    summary = {"preset": preset, "rounds": rounds, "test_episodes": episodes,
               "wall_s": round(wall, 1), "agents": results,
               "departures": {a: [list(d) for d in departures(c)] for a, c in configs.items()}}
    with open(os.path.join(out, "table1.json"), "w") as f:
        json.dump(summary, f, indent=1)
    with open(os.path.join(out, "table1.md"), "w") as f:
        f.write(table_markdown(summary))
    figures(out, agents)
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


def _tested(evaluation: dict) -> dict:
    """Success per round, its mean, and the mean steps to goal over rounds that scored."""
    rates = evaluation["success_rate"]
    steps = [s for s, r in zip(evaluation["steps_to_goal"], rates) if r > 0]
    return {"success_rate": rates, "mean": float(np.mean(rates)),
            "steps_to_goal": float(np.mean(steps)) if steps else None}


def table_markdown(summary: dict) -> str:
    """Table 1: the last exploiter of each round and, where selection kept one, the best."""
    kept = any("best" in r for r in summary["agents"].values())
    lines = [f"Table 1 (preset `{summary['preset']}`, {summary['rounds']} rounds, "
             f"{summary['test_episodes']} test episodes each; this command's wall time "
             f"{summary['wall_s'] / 60:.1f} min, where runs it found trained were only tested; "
             f"training: each agent's training time, summed over its resumes)",
             "",
             "| agent | model | success rate per round | mean | steps to goal | paper per round | "
             "paper mean | training |", "|---|---|---|---|---|---|---|---|"]

    def row(label, model, r, paper, paper_mean, training):
        steps = f"{r['steps_to_goal']:.1f}" if r["steps_to_goal"] is not None else "-"
        return (f"| {label} | {model} | {' '.join(f'{v:.3f}' for v in r['success_rate'])} | "
                f"{r['mean']:.3f} | {steps} | {paper} | {paper_mean} | {training} |")

    for r in summary["agents"].values():
        paper = " ".join(f"{v:.3f}" for v in r["paper"]) if r["paper"] else PAPER_SHAPED
        paper_mean = f"{r['paper_mean']:.3f}" if r["paper_mean"] is not None else ""
        lines.append(row(r["label"], "last", r, paper, paper_mean,
                         f"{r['train_wall_s'] / 60:.1f} min"))
        if "best" in r:
            lines.append(row("", "best kept", r["best"], "", "", ""))
    lines += ["", "| agent | first training goal, iteration per round | training goals per round |",
              "|---|---|---|"]
    for r in summary["agents"].values():
        first = " ".join(str(g) if g >= 0 else "-" for g in r["first_goal_iteration"])
        lines.append(f"| {r['label']} | {first} | "
                     f"{' '.join(f'{g:,}' for g in r['training_goals'])} |")
    platforms = sorted({str(p) for r in summary["agents"].values()
                        for p in r["train_platforms"]})
    lines += ["", f"Trained on: {'; '.join(platforms)} (the CPU kind and JAX's version move "
              "the numbers: rundir.platform)."]
    for r in summary["agents"].values():
        if r.get("fifo_prefix_iterations"):
            lines += ["", f"{r['label']} started at iteration {r['fifo_prefix_iterations']} "
                      f"of {LABELS['ce-rmr']}'s run: up to there the two are one computation "
                      "(RMR had kept no memory), and its training time includes theirs."]
    if kept:
        lines += ["", "last: the exploiter at the end of training (the paper's text). best kept: "
                  "the one that scored most in the selection episodes after each chunk (the "
                  "reference code's protocol), tested on the same test episodes."]
    lines += _departures_markdown(summary.get("departures", {}), summary["agents"])
    return "\n".join(lines) + "\n"


def _departures_markdown(by_agent: dict, agents: dict) -> list[str]:
    """Where the study's configs depart from the paper's, each field once with the agents
    it applies to, and why (`config.departures`)."""
    rows: dict = {}
    for agent, items in by_agent.items():
        for name, value, paper, why in items:
            rows.setdefault((name, repr(value), repr(paper), why), []).append(agents[agent]["label"])
    if not rows:
        return []
    lines = ["", "Departures from the paper's settings (the `paper` preset):", "",
             "| field | here | paper | agents | why |", "|---|---|---|---|---|"]
    for (name, value, paper, why), labels in rows.items():
        who = "all" if len(labels) == len(agents) else ", ".join(labels)
        lines.append(f"| `{name}` | {value} | {paper} | {who} | {why} |")
    return lines


def figures(out: str, agents) -> None:
    """Figure 4 and 5 analogues and the success rate over training (PNG)."""
    from hfojax.render import new_figure

    runs = {a: read_metrics(os.path.join(out, a)) for a in agents
            if os.path.exists(os.path.join(out, a, METRICS))}

    def band(ax, x, values, label):
        mean = np.nanmean(values, axis=0)
        ax.plot(x, mean, label=label)
        ax.fill_between(x, np.nanmin(values, axis=0), np.nanmax(values, axis=0), alpha=0.2)

    fig = new_figure((6, 4), 100)
    ax = fig.add_subplot()
    for agent in ("ddpg", "ce", "ce-rmr"):
        if agent in runs:
            band(ax, *_series(runs[agent], "mean_return"), LABELS[agent])
    ax.set(xlabel="environment steps", ylabel="mean reward per episode",
           title="Figure 4 analogue (binary reward; band: min-max over rounds)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(os.path.join(out, "fig4_reward.png"))

    ce = "ce-rmr" if "ce-rmr" in runs else ("ce" if "ce" in runs else None)
    if ce:
        rows = runs[ce][0]
        x = np.array([int(r["env_steps"]) for r in rows])
        fig = new_figure((6, 5), 100)
        ax1, ax2 = fig.add_subplot(2, 1, 1), fig.add_subplot(2, 1, 2, sharex=None)
        ax1.plot(x, [float(r["intrinsic_mean"]) for r in rows], color="tab:purple")
        ax1.set(ylabel="intrinsic reward", title=f"Figure 5 analogue ({LABELS[ce]}, round 0)")
        ax2.plot(x, [float(r["predictor_loss"] or "nan") for r in rows], color="tab:green")
        ax2.set(xlabel="environment steps", ylabel="predictor loss")
        kicks = [int(r["env_steps"]) for r in rows if int(r["kicks"]) > 0]
        goal_it = int(rows[-1]["first_goal_iteration"])
        n_envs = int(rows[0]["env_steps"]) // int(rows[0]["iteration"])
        for axis in (ax1, ax2):
            if kicks:
                axis.axvline(kicks[0], color="tab:blue", ls="--", label="first ball contact")
            if goal_it >= 0:
                axis.axvline(goal_it * n_envs, color="tab:red", ls="--", label="first goal")
        if kicks or goal_it >= 0:
            ax1.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(os.path.join(out, "fig5_curiosity.png"))

    fig = new_figure((6, 4), 100)
    ax = fig.add_subplot()
    for agent, rows in runs.items():
        band(ax, *_series(rows, "goal_rate"), LABELS[agent])
        if agent in PAPER_TABLE1:
            ax.axhline(np.mean(PAPER_TABLE1[agent]), ls=":", lw=1,
                       color=ax.lines[-1].get_color())
    ax.set(xlabel="environment steps", ylabel="goal rate of training episodes",
           title="Success over training (dotted: the paper's Table 1 means)", ylim=(-0.02, 1.02))
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(os.path.join(out, "success_rate.png"))
