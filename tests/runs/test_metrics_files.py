"""metrics.csv: a torn last row (a kill inside an append, a power cut) is dropped on resume;
anything else the reader does not understand is one line naming the line and what was
expected, and the file is left as it is."""

from __future__ import annotations

import csv
import os
import re
from pathlib import Path

import pytest

from hfojax import cli
from hfojax.errors import RunError
from hfojax.runs.config_record import read_config
from hfojax.runs.files import METRICS
from hfojax.runs.metrics import METRIC_COLUMNS, truncate_metrics
from hfojax.runs.run import Run
from hfojax.study.report import read_metrics
from tests.runs.helpers import copied, copy_run, one_line_error, read_rows, snapshot


def _torn(saved_run, tmp_path, tail):
    run_dir = copy_run(saved_run, str(tmp_path / "run"))
    with open(os.path.join(run_dir, METRICS), "a") as f:
        f.write(tail)  # no newline: the rest of the row was never written
    config, seeds, seed = read_config(run_dir)
    run = Run(config, run_dir, seeds, seed)
    truncate_metrics(os.path.join(run_dir, METRICS), run.load()[1])
    return read_rows(run_dir, drop=())


def test_resume_drops_a_torn_row_after_the_checkpoint(saved_run, tmp_path):
    rows = _torn(saved_run, tmp_path, "0,1,80,640,8")
    assert [int(r["iteration"]) for r in rows] == [40]


@pytest.mark.parametrize("tail", ["0,1", "0,1,8"])
def test_resume_drops_a_torn_row(tail, saved_run, tmp_path):
    rows = _torn(saved_run, tmp_path, tail)
    assert [int(r["iteration"]) for r in rows] == [40]
    assert all(None not in r.values() and "" not in (r["seed"], r["chunk"]) for r in rows)


@pytest.mark.parametrize("column,value,kind", [
    ("episodes", "lots", "an integer"),
    ("kicks", "1.5", "an integer"),  # a number, but not the integer the readers parse
    ("goal_rate", "high", "a number")])
def test_a_hand_edited_metrics_value_is_one_line(saved_run, tmp_path, capsys, column, value,
                                                 kind):
    run_dir = copy_run(saved_run, str(tmp_path / "run"))
    rows = read_rows(run_dir, drop=())
    rows[0][column] = value
    with open(os.path.join(run_dir, METRICS), "w", newline="") as f:
        writer = csv.DictWriter(f, METRIC_COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    before = snapshot(run_dir)
    assert cli.main(["train", "--resume", run_dir]) == 2
    line = one_line_error(capsys, f"line 2: {column} = '{value}' is not {kind}")
    assert METRICS in line
    assert snapshot(run_dir) == before
    with pytest.raises(RunError, match=f"{column} = '{value}'"):  # the study's reader too
        read_metrics(run_dir)


def _rewrite_metrics(run_dir, edit):
    path = Path(run_dir, METRICS)
    lines = path.read_bytes().split(b"\r\n")
    edit(lines)
    path.write_bytes(b"\r\n".join(lines))


def _cell(column, value):
    """An edit of metrics.csv's first row: `column` set to `value` (bytes)."""
    def edit(lines):
        fields = lines[1].split(b",")
        fields[METRIC_COLUMNS.index(column)] = value
        lines[1] = b",".join(fields)
    return edit


GARBLED = {
    "header": (lambda lines: lines.__setitem__(0, lines[0].replace(b"seed", b"sXed")),
               "line 1: not metrics.csv's header (unknown column(s) 'sXed'; no 'seed'); "
               "expected seed,chunk,iteration,"),
    "nan": (_cell("mean_return", b"nan"), "line 2: mean_return = 'nan' is not a finite number"),
    "blank": (_cell("wall_s", b""), "line 2: wall_s = '' is not a number"),
    "short row": (lambda lines: lines.insert(2, b"0,1,40"),
                  "line 3: 3 values where its header has 24 columns"),
    "not UTF-8": (_cell("goals", b"\xff"), "line 2: byte 0xff is not UTF-8 text"),
}


@pytest.mark.parametrize("kind", sorted(GARBLED))
def test_a_garbled_metrics_file_is_left_as_it_is_with_a_one_line_error(kind, checked_run,
                                                                       tmp_path, capsys):
    run_dir = copied(checked_run, tmp_path)
    edit, needle = GARBLED[kind]
    _rewrite_metrics(run_dir, edit)
    before = snapshot(run_dir)
    assert cli.main(["train", "--resume", run_dir, "--set", "train_iters=120"]) == 2
    line = one_line_error(capsys, needle)
    assert line.startswith(f"hfojax train: error: {run_dir}/{METRICS}, line "), line
    assert snapshot(run_dir) == before
    with pytest.raises(RunError, match=re.escape(needle)):  # the study's reader too
        read_metrics(run_dir)
