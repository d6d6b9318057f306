"""What the tests of the runs layer share: tiny configs, a run's rows and checkpoint, one-line
errors, snapshots and copies of run directories, damaged files."""

from __future__ import annotations

import csv
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hfojax.learner.presets import make_config
from hfojax.runs.config_record import read_config
from hfojax.runs.files import CHECKPOINT, CONFIG, METRICS
from hfojax.runs.run import Run
from tests.tiny_runs import TINY, sets


LONG = {**TINY, "train_iters": 400, "chunk_iters": 40}
CHUNK = TINY["chunk_iters"]
ENV = {**os.environ, "JAX_PLATFORMS": "cpu"}


def tiny_config(agent="ddpg", **over):
    return make_config("quick", agent, **{**TINY, **over})


def read_rows(run_dir, drop=("wall_s",)):
    with open(os.path.join(run_dir, METRICS)) as f:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(f)]


def checkpoint_iteration(run_dir) -> int:
    config, seeds, seed = read_config(run_dir)
    return Run(config, run_dir, seeds, seed).load()[1]


def wait_for(predicate, timeout, proc=None, what=""):
    t0 = time.monotonic()
    while not predicate():
        if proc is not None and proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"the run ended (rc {proc.returncode}) before {what}:\n{out}\n{err}")
        if time.monotonic() - t0 > timeout:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


def n_rows(run_dir) -> int:
    path = os.path.join(run_dir, METRICS)
    if not os.path.exists(path):
        return 0
    with open(path) as f:
        return max(sum(1 for _ in f) - 1, 0)


def train_cmd(out, values=LONG, seeds=2):
    return [sys.executable, "-m", "hfojax", "train", "--agent", "ce-rmr", "--seeds", str(seeds),
            "--out", out, *sets(values)]


def one_line_error(capsys, needle, silent=False):
    """`silent`: nothing was printed to stdout before the error either."""
    captured = capsys.readouterr()
    assert not silent or captured.out == "", captured.out
    err = captured.err.strip().splitlines()
    assert len(err) == 1, err
    assert needle in err[0], err
    assert "Traceback" not in err[0]
    return err[0]


def quiet(_line):
    pass


def copied(run_dir, tmp_path, name="run"):
    return shutil.copytree(run_dir, str(tmp_path / name))


def damage(path, size=4096):
    """`size` random bytes in the middle of a file (its length unchanged)."""
    blob = bytearray(Path(path).read_bytes())
    middle = len(blob) // 2
    blob[middle:middle + size] = np.random.default_rng(0).bytes(size)[:len(blob) - middle]
    Path(path).write_bytes(bytes(blob))


def temp_files(run_dir):
    return [n for n in os.listdir(run_dir) if ".tmp" in n]


def dead_pid() -> int:
    """The id of a process that has ended."""
    proc = subprocess.Popen(["true"])
    proc.wait()
    return proc.pid


def snapshot(run_dir):
    return {name: (Path(run_dir, name).read_bytes(),
                   os.stat(os.path.join(run_dir, name)).st_mtime_ns)
            for name in sorted(os.listdir(run_dir))}


def copy_run(src, dst, names=(CONFIG, METRICS, CHECKPOINT)):
    os.makedirs(dst)
    for name in names:
        with open(os.path.join(src, name), "rb") as f, open(os.path.join(dst, name), "wb") as g:
            g.write(f.read())
    return dst
