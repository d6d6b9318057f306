"""Greedy success over training, per seed, from run directories' selection episodes.

    python experiments/selection_curves.py RUN_DIR [RUN_DIR ...] [--last 5] [--until N] [--png FILE]
        [--column NAME [--log-y]]

Reads `select_success` from each run's metrics.csv (the `select_episodes`
greedy episodes played after every chunk, `Config.select_episodes`) and
prints one JSON line per run and seed: the curve, its last value, its best
value and iteration, and the mean of its last `--last` chunks, all up to
iteration `--until` (default: the whole run). `--png FILE` also draws the
curves, with the paper's Table 1 means for CE (dotted) and CE + RMR (dashed).
`--column NAME` reads another column of metrics.csv instead, one value per
chunk (`replay_mean_return`: what FIFO forgets and RMR keeps; `goals`), and
draws it without the paper's lines.
"""

from __future__ import annotations

import argparse
import json
import os

from hfojax.study.report import LABELS, PAPER_TABLE1, read_metrics
from hfojax.runs.files import METRICS
from hfojax.runs.metrics import METRIC_COLUMNS

SELECTION = "select_success"
CURVE_COLUMNS = tuple(c for c in METRIC_COLUMNS if c not in ("seed", "chunk", "iteration"))


def curves(run_dir: str, last: int, until: int | None = None,
           column: str = SELECTION) -> list[dict]:
    by_seed = {seed: mine for seed, rows in read_metrics(run_dir).items()
               if (mine := [r for r in rows if r[column] != ""
                            and (until is None or int(r["iteration"]) <= until)])}
    if not by_seed:
        raise SystemExit(f"{run_dir}: no {column} values in {METRICS}"
                         + (" (Config.select_episodes = 0)" if column == SELECTION else ""))
    out = []
    for seed, mine in sorted(by_seed.items()):
        values = [float(r[column]) for r in mine]
        best = max(range(len(values)), key=lambda i: (values[i], i))
        out.append({"run": run_dir, "seed": seed, "iterations": int(mine[-1]["iteration"]),
                    "last": values[-1], "best": values[best],
                    "best_iteration": int(mine[best]["iteration"]),
                    f"mean_last_{last}": round(sum(values[-last:]) / len(values[-last:]), 4),
                    "curve": values, "curve_iterations": [int(r["iteration"]) for r in mine]})
    return out


def plot(lines: list[dict], path: str, column: str = SELECTION, log_y: bool = False) -> None:
    """The curves, one line per run and seed, against iterations (PNG)."""
    from hfojax.env.render import new_figure

    fig = new_figure((6, 4), 100)
    ax = fig.add_subplot()
    runs = list(dict.fromkeys(line["run"] for line in lines))
    for line in lines:  # a colour per seed, a line style per run: a seed's runs side by side
        ax.plot(line["curve_iterations"], line["curve"], lw=1, color=f"C{line['seed'] % 10}",
                ls=("-", "--", ":", "-.")[runs.index(line["run"]) % 4],
                label=f"{os.path.basename(os.path.normpath(line['run']))}, seed {line['seed']}")
    if column == SELECTION:
        for agent, style in (("ce", ":"), ("ce-rmr", "--")):
            paper_mean = sum(PAPER_TABLE1[agent]) / len(PAPER_TABLE1[agent])
            ax.axhline(paper_mean, ls=style, lw=1, color="grey", label=f"paper, {LABELS[agent]}")
        ax.set(ylabel="greedy success (selection episodes)", ylim=(-0.02, 1.02),
               title="Greedy success after every chunk")
    else:
        ax.set(ylabel=column, title=f"{column} after every chunk ({METRICS})",
               yscale="log" if log_y else "linear")
    ax.set(xlabel="training iteration")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dirs", nargs="+")
    parser.add_argument("--last", type=int, default=5, help="chunks in the closing mean")
    parser.add_argument("--until", type=int, default=None, metavar="N",
                        help="read the curves up to iteration N")
    parser.add_argument("--png", metavar="FILE", help="draw the curves into FILE")
    parser.add_argument("--column", default=SELECTION, choices=CURVE_COLUMNS, metavar="NAME",
                        help=f"the metrics.csv column to read (default {SELECTION}; "
                             f"one of {', '.join(CURVE_COLUMNS)})")
    parser.add_argument("--log-y", action="store_true",
                        help="a log scale for --column's values (zeros are left out)")
    args = parser.parse_args(argv)
    if args.last < 1:
        parser.error(f"--last: {args.last} must be >= 1")
    if args.log_y and args.column == SELECTION:
        parser.error(f"--log-y: only with a --column other than {SELECTION}")
    lines = [line for run_dir in args.run_dirs
             for line in curves(run_dir, args.last, args.until, args.column)]
    for line in lines:
        print(json.dumps(line))
    if args.png:
        plot(lines, args.png, args.column, args.log_y)
    return lines


if __name__ == "__main__":
    main()
