"""metrics.csv: a chunk's rows (`chunk_rows`), appended, read back, checked and cut back
to a checkpoint; and the first non-finite quantity of a chunk's outputs, which stops a
run before its row is written."""

from __future__ import annotations

import csv
import io
import math
import os

import numpy as np

from hfojax.errors import RunError
from hfojax.learner.config import Config
from hfojax.runs.files import atomic_write, read_text

METRIC_COLUMNS = (
    "seed", "chunk", "iteration", "env_steps", "episodes", "goals", "goal_rate", "outs",
    "timeouts", "kicks", "mean_return", "mean_length", "epsilon", "critic_loss", "actor_loss", "q",
    "explorer_critic_loss", "predictor_loss", "intrinsic_mean", "replay_size",
    "replay_mean_return", "select_success", "first_goal_iteration", "wall_s")
# The columns `chunk_rows` writes as integers, which the readers parse with `int`.
INTEGER_COLUMNS = frozenset((
    "seed", "chunk", "iteration", "env_steps", "episodes", "goals", "outs", "timeouts",
    "kicks", "replay_size", "first_goal_iteration"))
# Columns added after the first runs: an earlier metrics.csv lacks them (and, rewritten on
# resume, leaves them blank in its rows).
LATER_COLUMNS = frozenset(("select_success", "first_goal_iteration"))
# The columns a value may be blank in: a metric the run does not have (`chunk_rows`).
BLANK_COLUMNS = LATER_COLUMNS | frozenset((
    "critic_loss", "actor_loss", "q", "explorer_critic_loss", "predictor_loss"))


def read_metrics_rows(path: str) -> list[dict]:
    """The rows of metrics.csv, every column's value (blank where the column is not in the
    file); the last row dropped where it is torn (no line end: a kill inside an append, which
    always ends after the last checkpoint). Anything else the reader does not understand is
    a RunError naming the line and what was expected; the file is left as it is."""
    lines = read_text(path).split("\n")
    lines = [line.removesuffix("\r") for line in lines[:-1]]  # the last is "" or torn
    reader = csv.reader(lines)
    header = next(reader, None)
    if header is None:
        return []
    _check_header(path, header)
    rows = []
    for fields in reader:
        if not fields:
            continue  # a blank line
        if len(fields) != len(header):
            raise RunError(f"{path}, line {reader.line_num}: {len(fields)} values where its "
                           f"header has {len(header)} columns")
        row = dict(zip(header, fields))
        for column, value in row.items():
            _check_value(path, reader.line_num, column, value)
        rows.append({column: row.get(column, "") for column in METRIC_COLUMNS})
    return rows


def _check_header(path: str, header: list[str]) -> None:
    """RunError unless `header` is metrics.csv's (an earlier one may lack LATER_COLUMNS)."""
    unknown = [c for c in header if c not in METRIC_COLUMNS]
    missing = [c for c in METRIC_COLUMNS if c not in header and c not in LATER_COLUMNS]
    repeated = sorted({c for c in header if header.count(c) > 1})
    problems = [f"{what} {', '.join(map(repr, names))}" for what, names in
                (("unknown column(s)", unknown), ("no", missing), ("repeated", repeated)) if names]
    if problems:
        raise RunError(f"{path}, line 1: not metrics.csv's header ({'; '.join(problems)}); "
                       f"expected {','.join(METRIC_COLUMNS)}")


def _check_value(path: str, line: int, column: str, value: str) -> None:
    """RunError unless `value` is what `chunk_rows` writes in `column`."""
    if value == "" and column in BLANK_COLUMNS:
        return
    integer = column in INTEGER_COLUMNS
    try:
        number = (int if integer else float)(value)
    except ValueError:
        number = None
    if number is None or not math.isfinite(number):
        expected = "an integer" if integer else "a number" if number is None else \
            "a finite number"
        raise RunError(f"{path}, line {line}: {column} = {value!r} is not {expected}")


def write_metrics(path: str, rows: list[dict]) -> None:
    """metrics.csv with these rows only, written atomically."""
    out = io.StringIO()
    writer = csv.DictWriter(out, METRIC_COLUMNS)
    writer.writeheader()
    writer.writerows(rows)
    atomic_write(path, out.getvalue().encode())


def append_metrics(path: str, rows: list[dict]) -> None:
    """These rows at the end of metrics.csv (its header first if it is new), synced."""
    new = not os.path.exists(path)
    with open(path, "a", newline="") as f:
        writer = csv.DictWriter(f, METRIC_COLUMNS)
        if new:
            writer.writeheader()
        writer.writerows(rows)
        f.flush()
        os.fsync(f.fileno())

def truncate_metrics(path: str, iteration: int) -> list[dict]:
    """Keep the rows of metrics.csv at `path` up to `iteration` (those of the last
    checkpoint); returns them."""
    if not os.path.exists(path):
        return []
    rows = [r for r in read_metrics_rows(path) if int(r["iteration"]) <= iteration]
    write_metrics(path, rows)
    return rows


def _mean(x, mask):
    return float(np.sum(np.where(mask, x, 0.0)) / max(np.sum(mask), 1))


def chunk_rows(metrics, start: int, n: int, c: Config, first_goal, wall: float,
               first_seed: int = 0):
    """metrics.csv's rows of a chunk of `n` iterations from `start` (one per seed, from its
    outputs `metrics`) and the seeds' first goal iterations after it; `wall`: the
    training's seconds since iteration 0; `first_seed`: the number of the first seed
    (a seed slice's rows are numbered as in the whole run)."""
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
            "seed": first_seed + s, "chunk": (start + n - 1) // c.chunk_iters, "iteration": start + n,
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


LOSSES = ("critic_loss", "actor_loss", "q", "explorer_critic_loss", "explorer_actor_loss",
          "predictor_loss")


def first_non_finite(metrics: dict, start: int) -> str | None:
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
