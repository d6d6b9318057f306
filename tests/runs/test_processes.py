"""One run over 2 processes of 2 fake CPU devices each (`hfojax.runs.processes`), on
localhost, equals one process of 4 devices bit for bit but wall_s; a seed slice equals its
rows of the whole run; a process killed after a checkpoint ends the other within 90 s,
and `--resume` finishes the run to the numbers of one never interrupted."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from hfojax.learner.presets import make_config
from hfojax.runs.checksums import CheckedFiles
from hfojax.runs.files import BEST, CHECKPOINT, CHECKSUMS
from hfojax.runs.processes import HEARTBEAT_S
from hfojax.runs.run import Run
from tests.ports import free_port
from tests.runs.helpers import one_line_error, quiet, read_rows, wait_for
from tests.tiny_runs import sets

needs_devices = pytest.mark.skipif(jax.device_count() < 4, reason="needs 4 (fake) devices: "
                                   "XLA_FLAGS=--xla_force_host_platform_device_count=4")
pytestmark = needs_devices

AGENT = "ce-rmr"
RUN = {"chunk_iters": 20, "train_iters": 200}  # 10 chunks: time to kill after the first
ONE_SEED = {"chunk_iters": 20, "train_iters": 60}  # its environments sharded: collectives
# The tests' own XLA flags (tests/conftest.py) but 2 devices a process.
PROCESS_ENV = {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": " ".join(
    f if not f.startswith("--xla_force_host_platform_device_count") else
    "--xla_force_host_platform_device_count=2" for f in os.environ["XLA_FLAGS"].split())}
TIMEOUT_S = 600


def start_processes(args: list[str], n: int = 2) -> list[subprocess.Popen]:
    coordinator = f"127.0.0.1:{free_port()}"
    return [subprocess.Popen(
        [sys.executable, "-m", "hfojax", "train", *args, "--coordinator", coordinator,
         "--num-processes", str(n), "--process-id", str(i)],
        env=PROCESS_ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for i in range(n)]


def finish(procs) -> list[str]:
    outs = []
    for proc in procs:
        out, err = proc.communicate(timeout=TIMEOUT_S)
        assert proc.returncode == 0, err[-3000:]
        outs.append(out)
    return outs


def train_args(out: str, seeds: int, values: dict) -> list[str]:
    return ["--preset", "tiny", "--agent", AGENT, "--seeds", str(seeds), "--out", out,
            *sets(values)]


def reference(tmp_path, name: str, seeds: int, values: dict, devices=4, seed_slice=None):
    """The run trained in this process, over `devices` of its 4 fake devices."""
    run_dir = str(tmp_path / name)
    run = Run(make_config("tiny", AGENT, **values), run_dir, seeds, 0, devices, seed_slice)
    assert run.train(log=quiet) == 0
    return run_dir


def assert_same_run(a: str, b: str) -> None:
    """The same metrics rows but wall_s, and the same checkpoint and best model bytes."""
    assert read_rows(a) == read_rows(b)
    for name in (CHECKPOINT, BEST):
        assert Path(a, name).read_bytes() == Path(b, name).read_bytes(), name


@pytest.fixture(scope="module")
def one_process(tmp_path_factory):
    """4 seeds over this process's 4 devices, one each: the run the others are held to."""
    return reference(tmp_path_factory.mktemp("one"), "one", 4, RUN)


def states(run_dir: str):
    return jax.tree.leaves(Run.open(run_dir).load(log=quiet)[0])


@pytest.mark.parametrize("seeds", [4, 1], ids=["seeds-axis", "environments-axis"])
def test_two_processes_equal_one_of_four_devices(tmp_path, one_process, seeds):
    out = str(tmp_path / "two")
    values = RUN if seeds == 4 else ONE_SEED
    outs = finish(start_processes(train_args(out, seeds, values)))
    # progress printed once, by process 0 (gloo's own lines aside)
    ours = [[line for line in out.splitlines() if not line.startswith("[Gloo]")] for out in outs]
    last = values["train_iters"]
    assert any(f"it {last}/{last}" in line for line in ours[0]) and ours[1] == []
    one = one_process if seeds == 4 else reference(tmp_path, "one", seeds, values)
    assert sorted(os.listdir(out)) == sorted(os.listdir(one))
    assert_same_run(out, one)


def test_a_slice_with_as_many_seeds_a_device_equals_it_bit_for_bit(tmp_path, one_process):
    """Seeds 1 and 2 over 2 devices, one each, as in the whole run over 4."""
    part = reference(tmp_path, "part", 4, RUN, devices=2, seed_slice=(1, 3))
    assert read_rows(part) == [r for r in read_rows(one_process) if r["seed"] in ("1", "2")]
    for x, y in zip(states(one_process), states(part)):
        np.testing.assert_array_equal(np.asarray(x)[1:3], np.asarray(y))
    files = json.loads(Path(part, CHECKSUMS).read_text())["files"]
    assert {r.get("seed_slice") == [1, 3] for n in (CHECKPOINT, BEST) for r in files[n]} == {True}
    assert json.loads(Path(part, "config.json").read_text())["seed_slice"] == [1, 3]
    assert Run.open(part).seed_slice == (1, 3)


@pytest.mark.slow
def test_a_slice_on_one_device_equals_its_rows_of_the_whole_run(tmp_path, one_process):
    """The same counts in the metrics rows, their means to float32's rounding: XLA
    compiles a program of 2 seeds on a device otherwise than one of 1, so the states
    differ in float32's last bits (which a long run grows)."""
    part = reference(tmp_path, "part", 4, RUN, devices=1, seed_slice=(1, 3))
    whole = [r for r in read_rows(one_process) if r["seed"] in ("1", "2")]
    for a, b in zip(read_rows(part), whole, strict=True):
        assert a.keys() == b.keys()
        for k in a:
            if "." in a[k] + b[k]:  # a mean
                assert float(a[k]) == pytest.approx(float(b[k]), rel=1e-3, abs=1e-5), k
            else:  # a count, the seed's number, an iteration
                assert a[k] == b[k], k
    for x, y in zip(states(one_process), states(part)):
        np.testing.assert_allclose(np.asarray(x)[1:3], np.asarray(y), rtol=1e-5, atol=1e-7)


def test_seeds_that_do_not_divide_are_padded(tmp_path, one_process):
    """3 seeds over 4 devices: a fourth, padding, seed beside them; their rows and states
    are those of the first 3 of 4 seeds over the 4 devices."""
    three = reference(tmp_path, "three", 3, RUN)
    assert read_rows(three) == [r for r in read_rows(one_process) if r["seed"] != "3"]
    for x, y in zip(states(one_process), states(three)):
        np.testing.assert_array_equal(np.asarray(x)[:3], np.asarray(y))


def checkpointed_iteration(run_dir: str) -> int:
    """The newest checkpoint's iteration in checksums.json (0 before the first)."""
    try:
        return (CheckedFiles(run_dir).records(CHECKPOINT) or [{}])[0].get("iteration", 0)
    except Exception:  # noqa: BLE001 (the directory or checksums.json not written yet)
        return 0


def test_a_killed_process_ends_the_other_and_the_run_resumes(tmp_path, one_process):
    out = str(tmp_path / "killed")
    procs = start_processes(train_args(out, 4, RUN))
    wait_for(lambda: checkpointed_iteration(out) >= RUN["chunk_iters"], TIMEOUT_S,
             procs[0], "the first checkpoint")
    procs[1].send_signal(signal.SIGKILL)
    t = time.monotonic()
    procs[0].communicate(timeout=90)  # JAX's runtime ends it HEARTBEAT_S after the kill
    assert time.monotonic() - t < 90 and HEARTBEAT_S < 90
    procs[1].communicate()
    done = Run.open(out).load(log=quiet)[1]  # verified, not damaged
    assert RUN["chunk_iters"] <= done < RUN["train_iters"]
    # resumed on 1 process of 4 devices, where it ran on 2 of 2
    assert Run.open(out, devices=4).train(resume=True, log=quiet) == 0
    assert_same_run(out, one_process)


@pytest.mark.parametrize("argv, needle", [
    (["--coordinator", "nohost"], "--coordinator 'nohost': expected HOST:PORT"),
    (["--coordinator", "127.0.0.1:1234"], "needs --num-processes and --process-id"),
    (["--coordinator", "127.0.0.1:1234", "--num-processes", "2", "--process-id", "2"],
     "--process-id = 2: must be an integer in [0, 1]"),
    (["--num-processes", "2"], "go with --coordinator"),
    (["--seeds", "5", "--seed-slice", "3:3"], "--seed-slice '3:3': expected A:B with 0 <= A < B <= 5"),
    (["--seeds", "5", "--seed-slice", "x"], "--seed-slice 'x'"),
])
def test_bad_process_flags_are_one_line_errors(tmp_path, capsys, no_training, argv, needle):
    from hfojax.cli import main

    assert main(["train", "--preset", "tiny", "--out", str(tmp_path / "r"), *argv]) == 2
    one_line_error(capsys, needle)
    assert no_training == []


def test_a_resume_takes_the_slice_of_its_run(tmp_path, capsys, no_training):
    from hfojax.cli import main

    assert main(["train", "--resume", str(tmp_path), "--seed-slice", "0:1"]) == 2
    one_line_error(capsys, "no --seeds, --seed or --seed-slice")
