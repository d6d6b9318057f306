"""The study's report: Table 1 (`table1.md`, from `table1.json`'s summary) and the figures.

`hfojax.study.reproduce` trains and tests the agents and calls `write_report`; the
experiments read a run's metrics with `read_metrics`.
"""

from __future__ import annotations

import json
import os

import numpy as np

from hfojax.env.render import new_figure
from hfojax.runs.files import METRICS
from hfojax.runs.metrics import read_metrics_rows

# Table 1 of the paper: success rate of the 5 rounds, 1000 test episodes each.
PAPER_TABLE1 = {
    "ddpg": [0.0, 0.0, 0.0, 0.0, 0.0],
    "ce": [0.978, 0.977, 0.917, 0.867, 0.858],
    "ce-rmr": [0.989, 0.988, 0.986, 0.964, 0.963],
}
# Hausknecht and Stone 2016 (hand-crafted reward): 0.80-1.00 scoring, 104-119 steps.
PAPER_SHAPED = "0.80-1.00 (Hausknecht and Stone 2016)"
LABELS = {"ddpg": "DDPG", "ce": "DDPG + CE", "ce-rmr": "DDPG + CE + RMR",
          "ce-rnd-rmr": "DDPG + CE (RND novelty) + RMR", "ddpg-shaped": "DDPG, hand-crafted reward"}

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


def tested(evaluation: dict) -> dict:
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
    lines += ["", "| agent | first training goal, iteration per round | training goals per round | "
              "first selection success >= 0.5, iteration per round | positive-return share of "
              "the replay per round |", "|---|---|---|---|---|"]
    for r in summary["agents"].values():
        first = " ".join(str(g) if g >= 0 else "-" for g in r["first_goal_iteration"])
        lines.append(f"| {r['label']} | {first} | "
                     f"{' '.join(f'{g:,}' for g in r['training_goals'])} | "
                     f"{_per_round(r.get('first_select_iteration'), str)} | "
                     f"{_per_round(r.get('replay_positive_share'), '{:.4f}'.format)} |")
    platforms = sorted({str(p) for r in summary["agents"].values()
                        for p in r["train_platforms"]})
    lines += ["", f"Trained on: {'; '.join(platforms)} (the CPU kind and JAX's version move "
              "the numbers: hfojax.runs.config_record.platform)."]
    if summary.get("extends"):
        went_on = ", ".join(f"{LABELS[a]} {i:,}" for a, i in summary["extends"]["iterations"].items())
        lines += ["", f"Each agent went on from its run in {summary['extends']['study']} (at "
                  f"iteration {went_on}), the same numbers as training from iteration 0; its "
                  "training time includes that study's."]
    for r in summary["agents"].values():
        if r.get("fifo_prefix_iterations"):
            lines += ["", f"{r['label']} started at iteration {r['fifo_prefix_iterations']} "
                      f"of {LABELS['ce-rmr']}'s run: up to there the two are one computation "
                      "(RMR had kept no memory), and its training time includes theirs."]
    if kept:
        lines += ["", "last: the exploiter at the end of training (the paper's text). best kept: "
                  "the one that scored most in the selection episodes after each chunk (the "
                  "reference code's protocol), tested on the same test episodes."]
    lines += _rmr_against_fifo_markdown(rmr_against_fifo(summary["agents"]))
    lines += _departures_markdown(summary.get("departures", {}), summary["agents"])
    return "\n".join(lines) + "\n"


def _per_round(values, fmt) -> str:
    """A column's values per round ("-": none; "n/a": a summary written before it)."""
    if values is None:
        return "n/a"
    return " ".join("-" if v is None else fmt(v) for v in values)


def rmr_against_fifo(agents: dict) -> dict | None:
    """RMR in its own role, where the study holds both CE agents: per round CE + RMR's
    test success less CE's (last and best kept) with their mean and standard deviation
    over rounds (ddof 1; None for one round), and side by side each agent's first
    iteration of selection success >= 0.5 and its replay's positive-return share."""
    if "ce" not in agents or "ce-rmr" not in agents:
        return None
    fifo, rmr = agents["ce"], agents["ce-rmr"]

    def less(a, b):
        d = np.asarray(a["success_rate"]) - np.asarray(b["success_rate"])
        return {"per_round": [round(float(v), 4) for v in d], "mean": round(float(d.mean()), 4),
                "sd": round(float(d.std(ddof=1)), 4) if d.size > 1 else None}

    out = {"last": less(rmr, fifo)}
    if "best" in fifo and "best" in rmr:
        out["best"] = less(rmr["best"], fifo["best"])
    for name in ("first_select_iteration", "replay_positive_share"):
        out[name] = {"fifo": fifo.get(name), "rmr": rmr.get(name)}
    return out


def _rmr_against_fifo_markdown(comparison: dict | None) -> list[str]:
    """`rmr_against_fifo` as two tables: the differences, and the rounds side by side."""
    if comparison is None:
        return []
    lines = ["", f"RMR less FIFO: {LABELS['ce-rmr']}'s test success minus {LABELS['ce']}'s "
             "(sd: over the rounds):", "", "| model | per round | mean | sd |", "|---|---|---|---|"]
    for model in ("last", "best"):
        if model in comparison:
            d = comparison[model]
            sd = f"{d['sd']:.3f}" if d["sd"] is not None else "-"
            lines.append(f"| {'best kept' if model == 'best' else model} | "
                         f"{' '.join(f'{v:+.3f}' for v in d['per_round'])} | {d['mean']:+.3f} | {sd} |")
    first, share = comparison["first_select_iteration"], comparison["replay_positive_share"]
    rounds = len(comparison["last"]["per_round"])

    def cell(values, i, fmt):
        return "n/a" if values is None else ("never" if values[i] is None else fmt(values[i]))

    lines += ["", "Per round, FIFO (CE) against RMR (CE + RMR): the first iteration whose "
              "selection success reached 0.5 (never: it did not), and the share of memories "
              "with a positive return in the replay at the end of training:", "",
              "| round | first 0.5, FIFO | first 0.5, RMR | positive share, FIFO | "
              "positive share, RMR |", "|---|---|---|---|---|"]
    for i in range(rounds):
        lines.append(f"| {i} | {cell(first['fifo'], i, str)} | {cell(first['rmr'], i, str)} | "
                     f"{cell(share['fifo'], i, '{:.4f}'.format)} | "
                     f"{cell(share['rmr'], i, '{:.4f}'.format)} |")
    return lines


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
        who = "all" if len(labels) == len(agents) else "; ".join(labels)
        lines.append(f"| `{name}` | {value} | {paper} | {who} | {why} |")
    return lines


def figures(out: str, agents) -> None:
    """Figure 4 and 5 analogues and the success rate over training (PNG)."""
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


def write_report(out: str, summary: dict, agents) -> None:
    """table1.json, table1.md and the figures of a study's `summary`, under `out`."""
    with open(os.path.join(out, "table1.json"), "w") as f:
        json.dump(summary, f, indent=1)
    with open(os.path.join(out, "table1.md"), "w") as f:
        f.write(table_markdown(summary))
    figures(out, agents)
