"""Reliability of runs: interruption and resume, a killed run, numerical health,
determinism, and one-line errors for bad input (nothing written).

The last part follows the reliability issue's four classes: 1. sizes (refused before
anything is allocated or compiled; every integer field in its dtype's range; what
fails inside XLA is one line), 2. checkpoints (verified where read, the previous one
to fall back to, a run killed in its first chunk resumed, no temp file left), 3.
metrics.csv and the other files (left as they are where not understood, no non-
finite row written), 4. what a user sees (the compile said, the ETA without it, a
second Ctrl-C at once).

The subprocess tests of interruption (SIGINT, SIGKILL, a second SIGINT) compile and
train several times over and are marked `slow` (`pytest -m slow tests/test_reliability.py`).
"""

from __future__ import annotations

import csv
import json
import os
import platform
import re
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import serialization

from hfojax import cli
from hfojax.learner import ddpg
from hfojax.env import golden
from hfojax.runs import files as run_files, run as training_run
from hfojax.learner import train as train_lib
from hfojax.learner.config import make_config
from hfojax.errors import InputError, RunError
from hfojax.study.report import read_metrics
from hfojax.study.reproduce import reproduce
from hfojax.env.referee import GOAL
from hfojax.runs.files import (BEST, CHECKPOINT, CHECKSUMS, CONFIG, FIFO_PREFIX, METRIC_COLUMNS,
                              METRICS, PREVIOUS, append_metrics, read_config)
from hfojax.runs.run import LOSSES, Run, evaluate_run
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


# --- interruption (slow) -----------------------------------------------------------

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


# --- numerical health ------------------------------------------------------------------

NON_FINITE = re.compile(r"error: non-finite (\w+) at iteration (\d+) \(seed (\d+)\); stopped, "
                        r"the last good checkpoint \(iteration (\d+)\) is kept")


def _finite_tree(tree) -> bool:
    return all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(tree)
               if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating))


def _stopped_run(run_dir, config):
    logs = []
    code = Run(config, run_dir, 1).train(log=logs.append)
    errors = [line for line in logs if line.startswith("error:")]
    return code, logs, errors


def test_injected_nan_stops_with_3_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch):
    """critic_loss NaN from the 51st update on (the 91st iteration, counted as the
    checkpoint counts completed iterations, inside the chunk (80, 120]): exit code 3, the
    message names it, checkpoint and metrics stop at 80."""
    original = ddpg.update
    bad_step = 50

    def poisoned(state, batch, reward, mc_return, lo, hi, **kw):
        new, metrics = original(state, batch, reward, mc_return, lo, hi, **kw)
        poison = state.step >= bad_step
        metrics = {**metrics, "critic_loss": jnp.where(poison, jnp.nan, metrics["critic_loss"])}
        metrics["finite"] = metrics["finite"] & ~poison
        return new, metrics

    monkeypatch.setattr(ddpg, "update", poisoned)
    config = tiny_config("ddpg", train_iters=160)
    run_dir = str(tmp_path / "run")
    code, logs, errors = _stopped_run(run_dir, config)
    assert code == 3
    assert len(errors) == 1, logs
    m = NON_FINITE.match(errors[0])
    assert m, errors[0]
    quantity, bad_it, seed, kept_it = m.group(1), int(m.group(2)), int(m.group(3)), int(m.group(4))
    learn_start = Run(config, run_dir, 1).trainer.learn_start
    assert (quantity, bad_it, seed, kept_it) == ("critic_loss", learn_start + bad_step + 1, 0,
                                                 80)
    state, it, _ = Run(config, run_dir, 1).load()
    assert it == kept_it < bad_it
    assert _finite_tree(state.exploiter)
    assert max(int(r["iteration"]) for r in read_rows(run_dir)) == kept_it


@pytest.fixture(scope="module")
def diverged_run(tmp_path_factory):
    """A real divergence: lr_critic = 1e30 blows the critic up at the first update."""
    config = tiny_config("ddpg", lr_critic=1e30, train_iters=120)
    run_dir = str(tmp_path_factory.mktemp("diverged") / "run")
    code, logs, errors = _stopped_run(run_dir, config)
    return config, run_dir, code, logs, errors


def test_real_divergence_is_caught(diverged_run):
    config, run_dir, code, logs, errors = diverged_run
    assert code == 3
    assert len(errors) == 1, logs
    m = NON_FINITE.match(errors[0])
    assert m, errors[0]
    quantity, bad_it, kept_it = m.group(1), int(m.group(2)), int(m.group(4))
    assert quantity in LOSSES
    learn_start = Run(config, run_dir, 1).trainer.learn_start
    assert bad_it >= learn_start
    state, it, _ = Run(config, run_dir, 1).load()
    assert it == kept_it and it <= bad_it  # the checkpoint holds no bad iteration
    assert _finite_tree(state.exploiter)
    rows = read_rows(run_dir)
    assert rows and max(int(r["iteration"]) for r in rows) == kept_it
    for r in rows:
        assert all(np.isfinite(float(r[k])) for k in ("critic_loss", "actor_loss", "q"))


def test_reported_bad_iteration_is_after_the_checkpoint(diverged_run):
    _, _, code, _, errors = diverged_run
    m = NON_FINITE.match(errors[0])
    assert int(m.group(4)) < int(m.group(2))


# --- determinism ---------------------------------------------------------------------

def test_same_key_same_metrics_different_key_different():
    config = tiny_config("ce-rmr")
    train = jax.jit(train_lib.make_train(config))
    get = lambda key: jax.device_get(train(jax.random.PRNGKey(key)))  # noqa: E731
    (s1, m1), (s2, m2), (_, m3) = get(0), get(0), get(1)
    assert set(m1) == set(m2)
    for name in m1:
        np.testing.assert_array_equal(m1[name], m2[name], err_msg=name)
    for a, b in zip(jax.tree.leaves(s1), jax.tree.leaves(s2)):
        np.testing.assert_array_equal(a, b)
    differ = [k for k in m1 if not np.array_equal(m1[k], m3[k])]
    assert {"critic_loss", "actor_loss", "intrinsic_mean", "predictor_loss"} <= set(differ), \
        differ


# --- bad input: one line, non-zero, nothing written -------------------------------------

def one_line_error(capsys, needle, silent=False):
    """`silent`: nothing was printed to stdout before the error either."""
    captured = capsys.readouterr()
    assert not silent or captured.out == "", captured.out
    err = captured.err.strip().splitlines()
    assert len(err) == 1, err
    assert needle in err[0], err
    assert "Traceback" not in err[0]
    return err[0]


@pytest.fixture
def no_training(monkeypatch):
    """Run.train replaced by a recorder, so a CLI that wrongly accepts input trains nothing."""
    calls = []
    monkeypatch.setattr(Run, "train", lambda self, **kw: calls.append(self.config) or 0)
    return calls


@pytest.mark.parametrize("values, needle", [
    ({"no_such_field": 1}, "no_such_field"),
    ({"batch_size": "a"}, "batch_size"),
    ({"gamma": 2}, "gamma"),
    ({"hidden": "abc"}, "hidden"),
    ({"lr_critic": float("nan")}, "lr_critic"),
    ({"lr_actor": True}, "Config.lr_actor = True: must be a finite number > 0"),
    ({"rmr_alpha": float("inf")}, "Config.rmr_alpha = inf: must be a finite number"),
    ({"select_episodes": -1}, "Config.select_episodes = -1: must be an integer in [0, "),
    ({"predictor_updates": 0},
     "Config.predictor_updates = 0: must be an integer in [1, 2147483647]"),
    ({"novelty_features": "ball"},
     "Config.novelty_features = 'ball': must be one of ['all', 'unrotated', 'unturned']"),
    ({"novelty": "rnd", "novelty_features": "unrotated"},
     "Config.novelty_features = 'unrotated': must be 'all' unless novelty is 'forward'"),
    ({"n_kinds": 3.0}, "Config.n_kinds = 3.0: must be 3 or 4"),
    ({"reward_kind": True}, "Config.reward_kind = True: must be 0 (binary) or 1 (hand-crafted)"),
    ({"hidden": [True, 64]}, "Config.hidden = (True, 64): must be a non-empty tuple of positive"),
    ({"advantage_alpha": 1.0}, "Config.advantage_alpha = 1.0: must be in [0, 1)"),
    ({"explorer_extrinsic": -1}, "Config.explorer_extrinsic = -1: must be a finite number >= 0"),
    ({"return_bound": 1}, "Config.return_bound = 1: must be true or false"),
    ({"positive_fraction": 1.5}, "Config.positive_fraction = 1.5: must be in [0, 1]"),
    ({"positive_fraction": 0.001},
     "Config.positive_fraction = 0.001: must be 0 or give at least one memory of the batch"),
    ({"positive_tries": 0}, "Config.positive_tries = 0: must be an integer in [1, 2147483647]"),
    ({"scripted_explorer": True}, "Config.scripted_explorer = True: needs curiosity = false"),
    ({"explorer_choice": "game"},
     "Config.explorer_choice = 'game': must be one of ['step', 'episode']"),
])
def test_bad_config_file_is_one_line_and_writes_nothing(values, needle, tmp_path, capsys,
                                                       no_training):
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps(values))
    out = tmp_path / "out"
    assert cli.main(["train", "--config", str(cfg), "--out", str(out)]) == 2
    one_line_error(capsys, needle)
    assert not out.exists() and not no_training


def test_bad_set_value_is_one_line(tmp_path, capsys, no_training):
    out = tmp_path / "out"
    assert cli.main(["train", "--out", str(out), "--set", "batch_size=a"]) == 2
    one_line_error(capsys, "Config.batch_size")
    assert not out.exists() and not no_training


@pytest.mark.parametrize("call, needle", [
    (lambda d: train_lib.evaluation_episodes(make_config("quick", "ce"), 0),
     "episodes = 0: must be an integer >= 1"),
    (lambda d: evaluate_run(d, -5), "episodes = -5: must be an integer in [1, 2147483647]"),
    (lambda d: evaluate_run(d, 10, seed=-1), "seed = -1: must be an integer in [0, 4294967295]"),
    (lambda d: evaluate_run(d, 10, seed=2**32), "seed = 4294967296: must be an integer in [0, "),
    (lambda d: Run(make_config("quick", "ce"), d, 0),
     "seeds = 0: must be an integer in [1, 2147483647]"),
    (lambda d: Run(make_config("quick", "ce"), d, 2, 1.5),
     "seed = 1.5: must be an integer in [0, 4294967295]"),
    (lambda d: Run(make_config("quick", "ce"), d, 2, 2**32),  # PRNGKey would wrap to 0
     "seed = 4294967296: must be an integer in [0, 4294967295]"),
    (lambda d: reproduce("quick", d, rounds=0), "rounds = 0: must be an integer >= 1"),
    (lambda d: reproduce("quick", d, episodes=2.5), "episodes = 2.5: must be an integer >= 1"),
    (lambda d: reproduce("quick", d, jobs=True), "jobs = True: must be an integer >= 1"),
])
def test_bad_public_api_argument_names_it_before_anything(call, needle, tmp_path):
    """The Python API's boundary: the argument and its range, before a file is read or written."""
    out = tmp_path / "out"
    with pytest.raises(InputError, match=re.escape(needle)):
        call(str(out))
    assert not out.exists()


def test_a_bug_keeps_its_traceback(tmp_path, monkeypatch):
    """Only refusals (`errors.REFUSALS`) are one line: a ValueError from inside the
    library, which bad input cannot cause, reaches the user whole."""
    def bug(self, **kw):
        raise ValueError("a shape mismatch deep inside")
    monkeypatch.setattr(Run, "train", bug)
    with pytest.raises(ValueError, match="deep inside"):
        cli.main(["train", "--out", str(tmp_path / "out")])


def test_bad_devices_is_one_line_before_anything(tmp_path, capsys, no_training):
    out = tmp_path / "out"
    assert cli.main(["train", "--out", str(out), "--devices", "9"]) == 2
    one_line_error(capsys, "--devices 9: must be in [1, ", silent=True)
    assert not out.exists() and not no_training


def test_unknown_preset_flag_names_it(tmp_path, capsys, no_training):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        cli.main(["train", "--preset", "nope", "--out", str(out)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "--preset" in err[-1] and "nope" in err[-1]
    assert not any("Traceback" in line for line in err)
    assert not out.exists() and not no_training


def test_unknown_preset_flag_is_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit):
        cli.main(["train", "--preset", "nope", "--out", str(tmp_path / "out")])
    one_line_error(capsys, "nope")


@pytest.mark.parametrize("how", ["config", "set"])
@pytest.mark.parametrize("field, value", [("preset", "nope"), ("agent", "ddpg")])
def test_preset_and_agent_in_config_are_not_ignored(how, field, value, tmp_path, capsys,
                                                    no_training):
    out = tmp_path / "out"
    if how == "config":
        cfg = tmp_path / "cfg.json"
        cfg.write_text(json.dumps({field: value}))
        argv = ["train", "--config", str(cfg), "--out", str(out)]
    else:
        argv = ["train", "--out", str(out), "--set", f"{field}={json.dumps(value)}"]
    code = cli.main(argv)
    trained = [getattr(c, field) for c in no_training]
    # either an error naming the field, or the value is honoured
    assert (code == 2 and field in capsys.readouterr().err) or trained == [value], (code, trained)


# --- model selection (the reference code's best model) -------------------------------

def test_selection_keeps_the_better_actor_and_the_later_on_a_tie(tmp_path):
    run = Run(tiny_config("ddpg", select_episodes=4), str(tmp_path), 2)
    state = run.fresh_state()
    goals = iter([[2, 1], [1, 1]])  # seed 0: 2/4 then 1/4; seed 1: 1/4 twice (a tie)

    def fake_episodes(keys, params, actor_params):
        outcomes = np.zeros((2, 5), np.int32)
        outcomes[:, GOAL] = next(goals)
        return {"outcomes": outcomes}

    run._select_episodes = fake_episodes
    first = state.exploiter.actor_params
    best, _ = run.select(state, 40, run.fresh_best(state))
    later = state.replace(exploiter=state.exploiter.replace(
        actor_params=jax.tree.map(lambda x: x + 1.0, first)))
    best, selected = run.select(later, 80, best)
    assert best["iteration"].tolist() == [40, 80]
    assert best["success"].tolist() == [0.5, 0.25]
    assert selected.tolist() == [0.25, 0.25]
    for kept, old in zip(jax.tree.leaves(best["actor_params"]), jax.tree.leaves(first)):
        np.testing.assert_array_equal(kept[0], old[0])
        np.testing.assert_array_equal(kept[1], old[1] + 1.0)


def test_best_written_before_a_lost_checkpoint_resumes_to_the_same_best(tmp_path):
    # A kill between the chunk's best.msgpack and its checkpoint: the resumed run
    # replays that chunk and keeps the same best as an uninterrupted run.
    config, quiet = tiny_config("ddpg"), (lambda _: None)
    full, cut = str(tmp_path / "full"), str(tmp_path / "cut")
    assert Run(config, full, 2).train(log=quiet) == 0
    assert Run(config, cut, 2).train(log=quiet, max_chunks=1) == 0
    first_checkpoint = Path(cut, CHECKPOINT).read_bytes()
    assert Run(config, cut, 2).train(resume=True, log=quiet) == 0
    with open(os.path.join(cut, CHECKPOINT), "wb") as f:
        f.write(first_checkpoint)  # best.msgpack is now a chunk ahead of the checkpoint
    assert Run(config, cut, 2).train(resume=True, log=quiet) == 0
    assert read_rows(cut) == read_rows(full)
    assert Path(cut, BEST).read_bytes() == Path(full, BEST).read_bytes()


@pytest.fixture(scope="module")
def saved_run(tmp_path_factory):
    """A run directory with a real checkpoint (of a fresh state: no training needed)."""
    run_dir = str(tmp_path_factory.mktemp("saved") / "run")
    run = Run(tiny_config("ddpg"), run_dir, 1)
    run.write_config()
    append_metrics(os.path.join(run_dir, METRICS), [{**{k: 0 for k in METRIC_COLUMNS}, "iteration": 40}])
    run.save(run.fresh_state(), 40, np.full(1, -1, np.int64))
    return run_dir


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


def test_saved_run_resumes_from_its_checkpoint(saved_run):
    assert checkpoint_iteration(saved_run) == 40


def test_a_second_trainer_of_a_run_directory_is_refused(saved_run, capsys):
    before = snapshot(saved_run)
    with Run.open(saved_run).exclusive():  # a first trainer holds it
        with pytest.raises(RunError, match="is being trained by another process"):
            Run.open(saved_run).train(resume=True)
        assert cli.main(["train", "--resume", saved_run]) == 2
        one_line_error(capsys, "is being trained by another process")
    with Run.open(saved_run).exclusive():  # released when the first one ends
        pass
    assert snapshot(saved_run) == before


def test_a_field_missing_from_an_old_config_json_takes_the_config_default(saved_run, tmp_path):
    # A run made before `select_episodes` existed kept no best model: it reads as 0,
    # the Config default, not as the quick preset's 200.
    run_dir = copy_run(saved_run, str(tmp_path / "old"), names=(CONFIG,))
    meta = json.loads(Path(run_dir, CONFIG).read_text())
    del meta["config"]["select_episodes"]
    with open(os.path.join(run_dir, CONFIG), "w") as f:
        json.dump(meta, f)
    assert read_config(saved_run)[0].select_episodes == 200
    assert read_config(run_dir)[0].select_episodes == 0


def test_a_checkpoint_from_before_explorer_acts_loads(saved_run, tmp_path):
    # Checkpoints written before `TrainingState.explorer_acts` (explorer_choice "step", which
    # only records it) lack the field; they load with it False, the rest unchanged.
    run_dir = copy_run(saved_run, str(tmp_path / "old"))
    path = os.path.join(run_dir, CHECKPOINT)
    raw = serialization.msgpack_restore(Path(path).read_bytes())
    del raw["state"]["explorer_acts"]
    with open(path, "wb") as f:
        f.write(serialization.msgpack_serialize(raw))
    config, seeds, seed = read_config(run_dir)
    old, it, _ = Run(config, run_dir, seeds, seed).load()
    new, _, _ = Run(config, saved_run, seeds, seed).load()
    assert it == 40 and old.explorer_acts.shape == (1, config.n_envs)
    assert not np.any(old.explorer_acts)
    for a, b in zip(jax.tree.leaves(old.replace(explorer_acts=new.explorer_acts)),
                    jax.tree.leaves(new)):
        np.testing.assert_array_equal(a, b)


def test_resume_refuses_a_foreign_format_version(saved_run, tmp_path, capsys, no_training):
    run_dir = copy_run(saved_run, str(tmp_path / "run"))
    path = os.path.join(run_dir, CONFIG)
    meta = json.loads(Path(path).read_text())
    meta["format_version"] = 99
    Path(path).write_text(json.dumps(meta))
    before = snapshot(run_dir)
    assert cli.main(["train", "--resume", run_dir]) == 2
    line = one_line_error(capsys, "version")
    assert "99" in line
    assert snapshot(run_dir) == before and not no_training


@pytest.mark.parametrize("damage", ["half", "first bytes", "empty", "garbage", "appended"])
@pytest.mark.parametrize("command", ["train", "evaluate"])
def test_damaged_checkpoint_is_corrupt_or_truncated(damage, command, saved_run, tmp_path,
                                                    capsys):
    run_dir = copy_run(saved_run, str(tmp_path / "run"))
    path = os.path.join(run_dir, CHECKPOINT)
    blob = Path(path).read_bytes()
    new = {"half": blob[: len(blob) // 2], "first bytes": blob[:10], "empty": b"",
           "garbage": bytes(range(256)) * 4, "appended": blob + b"\x00" * 7}[damage]
    Path(path).write_bytes(new)
    before = snapshot(run_dir)
    argv = ["train", "--resume", run_dir] if command == "train" else ["evaluate", run_dir]
    assert cli.main(argv) == 2
    one_line_error(capsys, "corrupt or truncated")
    assert snapshot(run_dir) == before


@pytest.mark.parametrize("command", ["train", "evaluate"])
def test_config_json_not_an_object_is_one_line(command, saved_run, tmp_path, capsys):
    run_dir = copy_run(saved_run, str(tmp_path / "run"))
    Path(run_dir, CONFIG).write_text("[1, 2]")
    argv = ["train", "--resume", run_dir] if command == "train" else ["evaluate", run_dir]
    assert cli.main(argv) == 2
    one_line_error(capsys, CONFIG)


@pytest.mark.parametrize("text, needle", [("{not json", "not valid JSON"),
                                          ('{"format_version": 1}', "bad config")])
def test_broken_config_json_is_one_line(text, needle, saved_run, tmp_path, capsys):
    run_dir = copy_run(saved_run, str(tmp_path / "run"))
    Path(run_dir, CONFIG).write_text(text)
    assert cli.main(["train", "--resume", run_dir]) == 2
    one_line_error(capsys, needle)


def test_train_out_refuses_an_existing_run(saved_run, capsys, no_training):
    before = snapshot(saved_run)
    assert cli.main(["train", "--out", saved_run, *sets(TINY)]) == 2
    one_line_error(capsys, "already holds a run")
    assert snapshot(saved_run) == before and not no_training


def test_train_out_refuses_a_run_without_checkpoint(saved_run, tmp_path, capsys, no_training):
    run_dir = copy_run(saved_run, str(tmp_path / "run"), names=(CONFIG, METRICS))
    before = snapshot(run_dir)
    code = cli.main(["train", "--out", run_dir, *sets({**TINY, "batch_size": 8})])
    assert code == 2 and not no_training
    assert snapshot(run_dir) == before


def test_train_out_on_a_file_is_one_line(tmp_path, capsys):
    path = tmp_path / "afile"
    path.write_text("x")
    assert cli.main(["train", "--out", str(path), *sets(TINY)]) == 2
    one_line_error(capsys, "afile")
    assert path.read_text() == "x"


# --- a torn metrics row (a kill inside a multi-write append, or a power cut) -------------

def _torn(saved_run, tmp_path, tail):
    run_dir = copy_run(saved_run, str(tmp_path / "run"))
    with open(os.path.join(run_dir, METRICS), "a") as f:
        f.write(tail)  # no newline: the rest of the row was never written
    config, seeds, seed = read_config(run_dir)
    run = Run(config, run_dir, seeds, seed)
    run.truncate_metrics(run.load()[1])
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


# --- golden files ---------------------------------------------------------------------

HEADER = {"type": "header", "server_param": {}}
EPISODE = {"commands": ["(dash 10)"], "states": [{}, {}], "category": "dash"}


def _lines(*objs):
    return "".join(json.dumps(o) + "\n" for o in objs).encode()


NOT_GOLDEN = {
    "text": b"hello world\n",
    "empty": b"",
    "binary": bytes(range(256)),
    "no header": _lines({"a": 1}),
    "a list": _lines([1]),
    "episode not an object": _lines(HEADER, 5),
    "episode lacks fields": _lines(HEADER, {"commands": []}),
    "states and commands mismatch": _lines(HEADER, {**EPISODE, "states": [{}]}),
    "unknown command": _lines(HEADER, {**EPISODE, "commands": ["(fly 1)"],
                                       "states": [{}, {}]}),
}
NOT_GOLDEN_BUGS = {
    "server_param a list": _lines({**HEADER, "server_param": [1, 2]}, EPISODE),
    "server_param out of range": _lines({**HEADER, "server_param": {"ball_decay": 5.0}},
                                        EPISODE),
    "states not objects": _lines(HEADER, {**EPISODE, "states": [1, 2]}),
    "states lack the player": _lines(HEADER, EPISODE),
    "header only": _lines(HEADER),
}


def _golden_one_line(path, capsys):
    code = golden.main([str(path)])
    captured = capsys.readouterr()
    assert code == 2, (code, captured.out[-300:])
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:"), err
    assert captured.out == ""


@pytest.mark.parametrize("name", sorted(NOT_GOLDEN))
def test_golden_rejects_a_non_golden_file(name, tmp_path, capsys):
    path = tmp_path / "file.jsonl"
    path.write_bytes(NOT_GOLDEN[name])
    _golden_one_line(path, capsys)


@pytest.mark.parametrize("name", sorted(NOT_GOLDEN_BUGS))
def test_golden_rejects_a_malformed_golden_file(name, tmp_path, capsys):
    path = tmp_path / "file.jsonl"
    path.write_bytes(NOT_GOLDEN_BUGS[name])
    _golden_one_line(path, capsys)


def test_golden_command_line_on_a_non_golden_file(tmp_path):
    path = tmp_path / "notes.txt"
    path.write_text("this is not a golden file\n")
    missing = tmp_path / "missing.jsonl"
    for target in (path, missing):
        done = subprocess.run([sys.executable, "-m", "hfojax.env.golden", str(target)],
                              capture_output=True, text=True, env=ENV, timeout=120)
        assert done.returncode == 2, done
        err = done.stderr.strip().splitlines()
        assert len(err) == 1 and str(target) in err[0], err
        assert done.stdout == ""


def test_fewer_seeds_share_the_first_keys_of_more(tmp_path):
    # `train --help`: seed i of N trains from split(PRNGKey(SEED), N)[i], so a 2-seed run
    # repeats the keys of reproduce's first 2 rounds, and --seed 1 is another key.
    config = make_config("quick", "ce", **TINY)
    keys = {(n, s): np.asarray(Run(config, str(tmp_path), n, s).keys()) for n, s in
            ((5, 0), (2, 0), (2, 1))}
    np.testing.assert_array_equal(keys[2, 0], keys[5, 0][:2])
    assert not np.array_equal(keys[2, 1][0], keys[5, 0][1])


@pytest.mark.parametrize("cpuinfo, kind", [
    ("processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 25\nmodel\t\t: 1\n"
     "flags\t\t: fpu sse2 avx avx2 fma\n\nprocessor\t: 1\nvendor_id\t: other\n",
     "AuthenticAMD family 25 model 1 avx2"),
    ("vendor_id\t: GenuineIntel\ncpu family\t: 6\nmodel\t\t: 85\nflags\t\t: avx2 avx512f\n",
     "GenuineIntel family 6 model 85 avx512f"),
    ("processor\t: 0\nBogoMIPS\t: 50.00\nFeatures\t: fp asimd\n", None),
    (None, None),
])
def test_a_run_records_the_cpu_kind_that_moves_its_numbers(cpuinfo, kind, tmp_path):
    # AVX2 and AVX-512 hosts compute other numbers from the same run (RESULTS.md): a run's
    # config.json names the kind (run_files.platform); without x86's fields, the machine's name.
    path = tmp_path / "cpuinfo"
    if cpuinfo is not None:
        path.write_text(cpuinfo)
    assert run_files.cpu_kind(str(path)) == (kind or platform.machine())
    assert run_files.platform().endswith(f":{run_files.cpu_kind()}:{len(os.sched_getaffinity(0))} "
                                      f"cores:jax {jax.__version__}")


# === The four classes: sizes, checkpoints, the run's other files, what a user sees ===

def quiet(_line):
    pass


@pytest.fixture(scope="module")
def checked_run(tmp_path_factory):
    """Two chunks of the tiny DDPG config, 2 seeds (the quick preset's selection): its
    checkpoints of iterations 80 and 40 and best models, with their checksums."""
    run_dir = str(tmp_path_factory.mktemp("checked") / "run")
    assert Run(tiny_config("ddpg"), run_dir, 2).train(log=quiet) == 0
    return run_dir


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


# --- 1. sizes: what cannot run is refused before anything is allocated or compiled -------

ABSURD = [({"n_envs": 10**8, "replay_capacity": 7 * 10**8}, 1, "staging"),
          ({}, 10**6, "replay"),
          ({"hidden": [10**7]}, 1, "networks")]


@pytest.mark.parametrize("values, seeds, part", ABSURD)
def test_an_absurd_size_is_refused_at_once_naming_its_fields(values, seeds, part, tmp_path,
                                                            capsys):
    out = tmp_path / "out"
    argv = ["train", "--agent", "ddpg", "--seeds", str(seeds), "--out", str(out),
            *sets({**TINY, **values})]
    assert cli.main(argv) == 2
    line = one_line_error(capsys, "of memory, more than the ", silent=True)
    assert f"{part} " in line and training_run.PART_FIELDS[part] in line, line
    assert "GB available" in line and "smaller" in line
    assert not out.exists()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    assert cli.main(argv) == 2  # the first call also traced JAX's primitives once
    assert time.perf_counter() - t0 < 1.0
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - peak < 100_000  # KiB
    one_line_error(capsys, "of memory")


def test_the_address_space_limit_is_part_of_the_estimate(tmp_path, monkeypatch):
    monkeypatch.setattr(resource, "getrlimit", lambda _: (2 * 10**9, resource.RLIM_INFINITY))
    with pytest.raises(RunError, match=r"needs about 2\.2 GB of address space, more than the "
                                       r"2\.0 GB the address-space limit allows"):
        Run(tiny_config("ddpg"), str(tmp_path / "run"), 1).train(log=quiet)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("values", [{"n_envs": 10**9, "replay_capacity": 10**9},
                                    {"n_envs": 10**8, "replay_capacity": 7 * 10**8}])
def test_an_absurd_size_under_an_address_space_limit_is_one_line(values, tmp_path):
    """The issue's probe: under an 8 GB address-space limit this hung on a lock, deaf to
    SIGTERM; now it is refused before anything is allocated."""
    limited = ["sh", "-c", f'ulimit -v {8 * 2**20} && exec "$@"', "sh"]  # KiB
    done = subprocess.run([*limited, sys.executable, "-m", "hfojax", "train", "--agent", "ddpg",
                           "--out", str(tmp_path / "out"), *sets({**TINY, **values})],
                          capture_output=True, text=True, env=ENV, timeout=60)
    assert done.returncode == 2 and done.stdout == "", done
    err = done.stderr.strip().splitlines()
    assert len(err) == 1 and "replay_capacity" in err[0], err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("values, needle", [
    ({"replay_capacity": 2**31},
     "Config.replay_capacity = 2147483648: must be an integer in [1, 715827882]"),
    ({"frames_per_trial": 40_000}, "Config.frames_per_trial = 40000: must be an integer in [1, "
                                   "32767]"),
    ({"train_iters": 2**31}, "Config.train_iters = 2147483648: must be an integer in [1, "
                             "2147483647]"),
    ({"n_envs": 4096, "train_iters": 10**6},
     "Config.train_iters = 1000000: must be <= 524287 with n_envs = 4096 (the explorer's "
     "steps are counted in an int32)"),
    ({"select_episodes": 10**7},
     "Config.select_episodes = 10000000: must be an integer in [0, 4286394]"),
    ({"hidden": (2**31,)},
     "Config.hidden = (2147483648,): must be a non-empty tuple of positive integers"),
    ({"warmup_iters": -1}, "Config.warmup_iters = -1: must be an integer in [0, 2147483647]"),
])
def test_every_integer_field_has_a_range_its_dtype_holds(values, needle):
    with pytest.raises(InputError, match=re.escape(needle)):
        make_config("quick", "ce-rmr", **values)


def test_an_error_inside_xla_is_one_line_naming_the_likely_fields(tmp_path, capsys,
                                                                  monkeypatch):
    def out_of_memory(self):
        raise jax.errors.JaxRuntimeError(
            "RESOURCE_EXHAUSTED: Out of memory while trying to allocate 8000000000 bytes.\n"
            "BufferAssignment OOM Debugging.")

    monkeypatch.setattr(Run, "fresh_state", out_of_memory)
    assert cli.main(["train", "--agent", "ddpg", "--out", str(tmp_path / "out"),
                     *sets(TINY)]) == 2
    line = one_line_error(capsys, "XLA failed: JaxRuntimeError: RESOURCE_EXHAUSTED: Out of "
                                  "memory while trying to allocate 8000000000 bytes.")
    assert "replay_capacity" in line and "n_envs" in line and "hidden" in line


# --- 2. checkpoints: verified where read, with the previous one to fall back to ---------

def test_a_damaged_checkpoint_is_detected_and_the_previous_one_used(checked_run, tmp_path,
                                                                    capsys):
    run_dir = copied(checked_run, tmp_path)
    damage(os.path.join(run_dir, CHECKPOINT))
    assert cli.main(["evaluate", run_dir, "--episodes", "4"]) == 0
    note = one_line_error(capsys, f"{CHECKPOINT} is corrupt or truncated (its SHA-256 is not")
    assert f"using the previous version, {run_dir}/{PREVIOUS[CHECKPOINT]} (iteration 40)" in note
    assert json.loads(Path(run_dir, "evaluation.json").read_text())["iteration"] == 40
    # a resume goes on from the previous one, and to the numbers of the run undamaged
    logs = []
    assert Run.open(run_dir).train(resume=True, log=logs.append) == 0
    assert [line for line in logs if "corrupt" in line] == [note.removeprefix("hfojax: ")]
    assert f"resuming {run_dir} at iteration 40" in logs
    assert read_rows(run_dir) == read_rows(checked_run)
    assert Path(run_dir, BEST).read_bytes() == Path(checked_run, BEST).read_bytes()
    for name in (CHECKPOINT, PREVIOUS[CHECKPOINT]):  # the damaged one was never kept
        assert Path(run_dir, name).read_bytes() == Path(checked_run, name).read_bytes()
    assert checkpoint_iteration(run_dir) == 80


@pytest.mark.parametrize("step", [0, 1, 2, 3])
def test_a_write_stopped_at_any_step_leaves_a_verified_version(step, tmp_path, monkeypatch):
    """A checkpoint's write, stopped before its `step`-th rename (3: not stopped): the
    checksums' record, the last good one's link as the previous, the new one's rename."""
    files = run_files.CheckedFiles(str(tmp_path))
    for i, data in enumerate((b"one", b"two")):
        files.write(CHECKPOINT, data, {"iteration": i})
    renames, real = [], os.replace

    def replace(src, dst):
        if len(renames) == step:
            raise KeyboardInterrupt  # a second Ctrl-C there (a kill -9 leaves the temp file)
        renames.append(dst)
        real(src, dst)

    monkeypatch.setattr(run_files.os, "replace", replace)
    if step < 3:
        with pytest.raises(KeyboardInterrupt):
            files.write(CHECKPOINT, b"three", {"iteration": 2})
    else:
        files.write(CHECKPOINT, b"three", {"iteration": 2})
    monkeypatch.setattr(run_files.os, "replace", real)
    assert not temp_files(tmp_path)
    reader = run_files.CheckedFiles(str(tmp_path))
    data, record, verified = reader.read(CHECKPOINT, quiet)
    assert verified and data == (b"three" if step == 3 else b"two")
    os.remove(tmp_path / CHECKPOINT)  # the latest lost: its previous is good too
    logs = []
    data, _, verified = run_files.CheckedFiles(str(tmp_path)).read(CHECKPOINT, logs.append)
    assert verified and data == (b"two" if step == 3 else b"one" if step < 2 else b"two")
    assert logs and "is missing; using the previous version" in logs[0]


def test_without_a_good_checkpoint_left_it_is_one_line_and_nothing_changes(checked_run,
                                                                          tmp_path, capsys):
    run_dir = copied(checked_run, tmp_path)
    for name in (CHECKPOINT, PREVIOUS[CHECKPOINT]):
        damage(os.path.join(run_dir, name))
    before = snapshot(run_dir)
    for argv in (["evaluate", run_dir], ["train", "--resume", run_dir]):
        assert cli.main(argv) == 2
        one_line_error(capsys, "corrupt or truncated (its SHA-256 is not the one recorded when "
                               "it was written), and no verified earlier version is left")
    assert snapshot(run_dir) == before


def test_a_damaged_best_model_falls_back_to_the_previous_one(checked_run, tmp_path, capsys):
    run_dir = copied(checked_run, tmp_path)
    damage(os.path.join(run_dir, BEST), size=64)
    assert cli.main(["evaluate", run_dir, "--episodes", "4", "--model", "best"]) == 0
    one_line_error(capsys, f"using the previous version, {run_dir}/{PREVIOUS[BEST]} "
                           f"(iteration 40)")
    assert json.loads(Path(run_dir, "evaluation_best.json").read_text())["iteration"] == 40


def test_a_run_directory_written_before_checksums_loads_and_says_so_once(checked_run,
                                                                         tmp_path):
    run_dir = copied(checked_run, tmp_path)
    for name in (CHECKSUMS, *PREVIOUS.values()):
        os.remove(os.path.join(run_dir, name))
    logs = []  # a resume at its end reads the checkpoint and the best model, trains nothing
    assert Run.open(run_dir).train(resume=True, log=logs.append) == 0
    notes = [line for line in logs if "no checksum" in line]
    assert notes == [f"note: {run_dir} was written by an earlier hfojax: its checkpoints carry "
                     f"no checksum and are read unverified (the next ones will carry one)"]
    assert f"resuming {run_dir} at iteration 80" in logs


@pytest.mark.parametrize("field, value, needle", [
    ("n_envs", 16, "n_envs: 8 -> 16"), ("seeds", 3, "seeds: 2 -> 3"),
    ("gamma", 0.5, "gamma: 0.99 -> 0.5")])
def test_a_config_json_edited_against_its_checkpoint_names_the_field(field, value, needle,
                                                                     checked_run, tmp_path,
                                                                     capsys):
    run_dir = copied(checked_run, tmp_path)
    meta = json.loads(Path(run_dir, CONFIG).read_text())
    (meta if field == "seeds" else meta["config"])[field] = value
    Path(run_dir, CONFIG).write_text(json.dumps(meta))
    before = snapshot(run_dir)
    for argv in (["evaluate", run_dir], ["train", "--resume", run_dir]):
        assert cli.main(argv) == 2
        line = one_line_error(capsys, needle)
        assert "corrupt" not in line and "was it edited?" in line
    assert snapshot(run_dir) == before


def test_a_checkpoint_the_disk_gives_back_otherwise_is_refused_the_last_kept(checked_run,
                                                                             tmp_path,
                                                                             monkeypatch):
    run_dir = copied(checked_run, tmp_path)
    run = Run.open(run_dir)
    state, it, first_goal = run.load(log=quiet)
    before = snapshot(run_dir)
    monkeypatch.setattr(run_files, "holds", lambda path, parts: False)
    with pytest.raises(RunError, match="the disk gave back other bytes than were written"):
        run.save(state, it + 40, first_goal)
    assert snapshot(run_dir) == before and not temp_files(run_dir)


def test_a_failed_write_leaves_no_temp_file(checked_run, tmp_path, capsys, monkeypatch):
    run_dir = copied(checked_run, tmp_path)

    def no_rename(src, dst):
        raise OSError(f"rename {src} failed")

    monkeypatch.setattr(run_files.os, "replace", no_rename)
    assert cli.main(["evaluate", run_dir, "--episodes", "4"]) == 2
    one_line_error(capsys, "evaluation.json.tmp")
    assert not temp_files(run_dir) and not os.path.exists(os.path.join(run_dir,
                                                                       "evaluation.json"))


def test_a_killed_writes_temp_files_are_removed_a_live_ones_kept(tmp_path):
    dead = dead_pid()
    names = [f"{CHECKPOINT}.tmp{dead}", f"evaluation.json.tmp{dead}", f"{FIFO_PREFIX}.tmp",
             f"{METRICS}.tmp{os.getpid()}", f"notes.txt.tmp{dead}"]
    for name in names:
        (tmp_path / name).write_bytes(b"x")
    assert run_files.remove_stale_temps(str(tmp_path)) == sorted(names[:3])
    assert sorted(os.listdir(tmp_path)) == sorted(names[3:])


def test_a_run_killed_in_its_first_chunk_resumes_from_its_config(checked_run, tmp_path,
                                                                 capsys):
    """Killed after the first chunk's metrics, before its checkpoint, inside its write:
    --out refuses the directory, --resume trains it from iteration 0, to the numbers of a
    run never killed, and leaves no temp file."""
    run_dir = str(tmp_path / "run")
    run = Run(tiny_config("ddpg"), run_dir, 2)
    run.write_config()
    append_metrics(os.path.join(run_dir, METRICS), read_rows(checked_run, drop=())[:2])
    dead = dead_pid()
    Path(run_dir, f"{CHECKPOINT}.tmp{dead}").write_bytes(b"\0" * 1000)
    assert cli.main(["train", "--out", run_dir, *sets(TINY)]) == 2
    one_line_error(capsys, f"already holds a run; use --resume {run_dir}")
    assert cli.main(["train", "--resume", run_dir]) == 0
    out = capsys.readouterr().out
    assert f"{run_dir} has no checkpoint yet (it stopped in its first chunk): training it " \
           f"from iteration 0" in out
    assert f"removed {CHECKPOINT}.tmp{dead} from {run_dir}" in out
    assert re.search(r"compiling the training program \(2 seed\(s\) x 8 environments, 40 "
                     r"iterations a chunk\)\.\.\.\ncompiled in \d+\.\d s\n", out), out
    assert read_rows(run_dir) == read_rows(checked_run)
    assert not temp_files(run_dir)
    assert Path(run_dir, CHECKPOINT).read_bytes() == Path(checked_run, CHECKPOINT).read_bytes()


# --- 3. metrics.csv and the other files: never rewritten with less -----------------------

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


def test_a_config_json_not_utf8_is_one_line(checked_run, tmp_path, capsys):
    run_dir = copied(checked_run, tmp_path)
    Path(run_dir, CONFIG).write_bytes(b'{"seeds": "\xe9"}')
    for argv in (["evaluate", run_dir], ["train", "--resume", run_dir]):
        assert cli.main(argv) == 2
        one_line_error(capsys, f"{CONFIG}, line 1: byte 0xe9 is not UTF-8 text")
    bad = tmp_path / "cfg.json"
    bad.write_bytes(b'{"gamma": "\xe9"}')
    assert cli.main(["train", "--config", str(bad), "--out", str(tmp_path / "out")]) == 2
    one_line_error(capsys, f"--config {bad}: 'utf-8' codec can't decode byte 0xe9")


def test_a_non_finite_metric_stops_the_run_before_its_row(tmp_path):
    """Any quantity of a chunk, not only a loss: here the replay's mean return."""
    run_dir = str(tmp_path / "run")
    run = Run(tiny_config("ddpg"), run_dir, 2)
    run._replay_mean_return = lambda state: np.array([0.0, np.nan], np.float32)
    logs = []
    assert run.train(log=logs.append) == 3
    assert [line for line in logs if line.startswith("error:")] == [
        f"error: non-finite replay_mean_return at iteration 40 (seed 1); stopped, nothing was "
        f"checkpointed ({run_dir} holds its config only)"]
    assert sorted(os.listdir(run_dir)) == [CONFIG]


@pytest.mark.slow
def test_a_diverging_run_stops_before_it_writes_a_non_finite_row(tmp_path):
    """init_std 1e30: the predictor's error, the explorer's pay, overflows at once."""
    run_dir = str(tmp_path / "run")
    logs = []
    code = Run(tiny_config("ce", init_std=1e30, train_iters=40), run_dir, 1).train(
        log=logs.append)
    assert code == 3
    assert [line for line in logs if line.startswith("error:")] == [
        f"error: non-finite intrinsic_mean at iteration 1 (seed 0); stopped, nothing was "
        f"checkpointed ({run_dir} holds its config only)"]
    assert sorted(os.listdir(run_dir)) == [CONFIG]


# --- 4. what a user sees while it runs ----------------------------------------------------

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
