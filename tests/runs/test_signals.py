"""Interruption and resume: SIGINT, SIGTERM or SIGKILL leave a checkpoint that resumes to
the numbers of an uninterrupted run; a second signal stops at once; the ETA leaves out the
compile.

The subprocess tests compile and train several times over and are marked `slow`
(`pytest -m slow tests/runs/test_signals.py`)."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hfojax import cli
from hfojax.runs.config_record import read_config
from hfojax.runs.files import CHECKPOINT, METRICS
from hfojax.runs.metrics import METRIC_COLUMNS
from hfojax.runs.run import Run
from tests.runs.helpers import (CHUNK, ENV, LONG, checkpoint_iteration, copied, n_rows, read_rows,
                                temp_files, tiny_config, train_cmd, wait_for)
from tests.tiny_runs import sets


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    """An uninterrupted run of the LONG config (2 seeds), in-process."""
    out = str(tmp_path_factory.mktemp("reference") / "run")
    assert cli.main(["train", "--agent", "ce-rmr", "--seeds", "2", "--out", out,
                     *sets(LONG)]) == 0
    return out


@pytest.mark.slow
def test_sigint_checkpoints_and_resume_equals_uninterrupted(reference_run, tmp_path):
    out = str(tmp_path / "run")
    proc = subprocess.Popen(train_cmd(out), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=ENV)
    try:
        wait_for(lambda: n_rows(out) >= 2, 300, proc, "the first chunk's metrics")
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr
    assert f"resume with: hfojax train --resume {out}" in stdout, stdout
    assert "Traceback" not in stderr
    stopped = checkpoint_iteration(out)  # a loadable checkpoint
    assert CHUNK <= stopped < LONG["train_iters"] and stopped % CHUNK == 0
    assert max(int(r["iteration"]) for r in read_rows(out)) == stopped
    done = subprocess.run([sys.executable, "-m", "hfojax", "train", "--resume", out],
                          capture_output=True, text=True, env=ENV, timeout=600)
    assert done.returncode == 0, done.stderr
    assert f"resuming {out} at iteration {stopped}" in done.stdout
    assert checkpoint_iteration(out) == LONG["train_iters"]
    assert read_rows(out) == read_rows(reference_run)


@pytest.mark.slow
def test_sigkill_leaves_a_loadable_checkpoint(reference_run, tmp_path, capsys):
    out = str(tmp_path / "run")
    proc = subprocess.Popen(train_cmd(out), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env=ENV)
    try:
        wait_for(lambda: os.path.exists(os.path.join(out, CHECKPOINT)) and n_rows(out) >= 4,
                 300, proc, "two chunks and a checkpoint")
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    kept = checkpoint_iteration(out)
    assert kept >= CHUNK and kept % CHUNK == 0
    # evaluate works on what the kill left
    assert cli.main(["evaluate", out, "--episodes", "4"]) == 0
    capsys.readouterr()
    assert json.loads(Path(out, "evaluation.json").read_text())["iteration"] == kept
    # at most one chunk of rows beyond the checkpoint (killed between metrics and save);
    # simulate that window for sure: a row of the next chunk without its checkpoint
    rows = read_rows(out, drop=())
    assert max(int(r["iteration"]) for r in rows) <= kept + CHUNK
    with open(os.path.join(out, METRICS), "a", newline="") as f:
        csv.DictWriter(f, METRIC_COLUMNS).writerow({**rows[-1], "iteration": kept + CHUNK})
    # resume one chunk: the rows after the checkpoint are dropped, then the run goes on
    config, seeds, seed = read_config(out)
    logs = []
    assert Run(config, out, seeds, seed).train(resume=True, max_chunks=1, log=logs.append) == 0
    now = checkpoint_iteration(out)
    assert now == kept + CHUNK
    rows = read_rows(out)
    for s in range(seeds):
        its = [int(r["iteration"]) for r in rows if int(r["seed"]) == s]
        assert its == list(range(CHUNK, now + 1, CHUNK)), its
    assert rows == [r for r in read_rows(reference_run) if int(r["iteration"]) <= now]


@pytest.mark.slow
def test_sigint_to_reproduce_lets_its_workers_checkpoint(tmp_path):
    """SIGINT to `reproduce --jobs 2` alone (a scheduler's signal; a terminal's Ctrl-C
    reaches the workers too): the workers get SIGTERM, their lines come through while they
    finish their chunk and checkpoint, and the study stops with a one-line error."""
    out, log = tmp_path / "study", tmp_path / "stdout.txt"
    endless = {**LONG, "train_iters": 1_000_000}  # both still training at the signal
    with open(log, "w") as stdout_file:  # a file: a pipe nobody reads would fill and block
        proc = subprocess.Popen(
            [sys.executable, "-m", "hfojax", "reproduce", "--out", str(out), "--jobs", "2",
             "--agents", "ddpg", "ce", "--rounds", "1", "--episodes", "4", *sets(endless)],
            stdout=stdout_file, stderr=subprocess.PIPE, text=True, env=ENV)
        try:
            wait_for(lambda: all(n_rows(out / a) >= 1 for a in ("ddpg", "ce")), 300, proc,
                     "both agents' first chunk")
            proc.send_signal(signal.SIGINT)
            _, stderr = proc.communicate(timeout=300)
        finally:
            if proc.poll() is None:
                proc.kill()
    stdout = log.read_text()
    assert proc.returncode == 2 and "Traceback" not in stderr, stderr
    assert stderr.strip().splitlines() == [
        "hfojax reproduce: error: interrupted: the workers checkpointed their last chunk; "
        "run the same command again to resume"]
    assert "stopping: each running agent finishes its chunk and checkpoints" in stdout
    for agent in ("ddpg", "ce"):
        run_dir = out / agent
        assert f"[{agent}] SIGTERM: finishing the current chunk, then checkpointing" in stdout
        assert f"[{agent}] stopped at iteration {checkpoint_iteration(run_dir)}" in stdout
        assert max(int(r["iteration"]) for r in read_rows(run_dir)) == \
            checkpoint_iteration(run_dir) < endless["train_iters"]


def test_the_eta_leaves_out_the_compile_and_a_second_signal_stops_at_once(checked_run,
                                                                         tmp_path,
                                                                         monkeypatch):
    """A resume whose compile takes 1,000 s (a faked clock): the ETA after its first chunk
    is that chunk's time, not the compile's. A first SIGINT then asks for the chunk's end,
    a second stops at once (KeyboardInterrupt), that chunk's checkpoint kept."""
    run_dir = copied(checked_run, tmp_path)
    clock, real = {"offset": 0.0}, time.perf_counter
    monkeypatch.setattr(time, "perf_counter", lambda: real() + clock["offset"])
    compiled = Run._compiled

    def slow(self, *args):
        program, seconds = compiled(self, *args)
        clock["offset"] += 1000.0
        return program, seconds + 1000.0

    monkeypatch.setattr(Run, "_compiled", slow)
    records, logs = [], []

    def progress(record):
        records.append(record)
        signal.raise_signal(signal.SIGINT)
        signal.raise_signal(signal.SIGINT)

    run = Run(tiny_config("ddpg", train_iters=160), run_dir, 2)
    before = signal.getsignal(signal.SIGINT)  # a test worker's may be SIG_IGN
    with pytest.raises(KeyboardInterrupt):
        run.train(resume=True, log=logs.append, progress=progress)
    assert [r["iteration"] for r in records] == [120]
    assert records[0]["eta_s"] < 500, records  # 40 iterations more at the first chunk's rate
    assert "SIGINT: finishing the current chunk, then checkpointing (again: stop at once, " \
           "without this chunk)" in logs
    assert signal.getsignal(signal.SIGINT) is before  # the handler put back
    assert checkpoint_iteration(run_dir) == 120 and not temp_files(run_dir)


@pytest.mark.slow
def test_a_second_sigint_stops_a_long_chunk_at_once(tmp_path):
    out, log = str(tmp_path / "run"), tmp_path / "stdout.txt"
    endless = {**LONG, "train_iters": 10**6, "chunk_iters": 10**5}  # minutes a chunk
    with open(log, "w") as stdout_file:
        proc = subprocess.Popen(train_cmd(out, endless, seeds=1), stdout=stdout_file,
                                stderr=subprocess.PIPE, text=True, env=ENV)
        try:
            wait_for(lambda: "compiled in" in log.read_text(), 300, proc, "the compile")
            time.sleep(1)
            proc.send_signal(signal.SIGINT)
            time.sleep(1)
            t0 = time.monotonic()
            proc.send_signal(signal.SIGINT)
            _, stderr = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert time.monotonic() - t0 < 10
    assert proc.returncode == 130 and stderr.strip() == "hfojax train: interrupted", stderr
    assert "SIGINT: finishing the current chunk" in log.read_text()
    assert not os.path.exists(os.path.join(out, CHECKPOINT)) and not temp_files(out)
