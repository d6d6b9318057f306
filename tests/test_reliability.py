"""Reliability of runs: interruption and resume, a killed run, numerical health,
determinism, and one-line errors for bad input (nothing written).

The two subprocess tests (SIGINT, SIGKILL) compile and train three times over
and are marked `slow` (`pytest -m slow tests/test_reliability.py`).
"""

from __future__ import annotations

import csv
import json
import os
import platform
from pathlib import Path
import re
import signal
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import serialization

from hfojax import cli, ddpg, golden, run_files
from hfojax import train as train_lib
from hfojax.config import make_config
from hfojax.errors import InputError, RunError
from hfojax.report import read_metrics
from hfojax.study import reproduce
from hfojax.referee import GOAL
from hfojax.run_files import (BEST, CHECKPOINT, CONFIG, METRIC_COLUMNS, METRICS, append_metrics,
                           read_config)
from hfojax.training_run import LOSSES, TrainingRun, evaluate_run
from tiny_runs import TINY, sets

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
    return TrainingRun(config, run_dir, seeds, seed).load()[1]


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
    assert TrainingRun(config, out, seeds, seed).train(resume=True, max_chunks=1, log=logs.append) == 0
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
    code = TrainingRun(config, run_dir, 1).train(log=logs.append)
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
    learn_start = TrainingRun(config, run_dir, 1).trainer.learn_start
    assert (quantity, bad_it, seed, kept_it) == ("critic_loss", learn_start + bad_step + 1, 0,
                                                 80)
    state, it, _ = TrainingRun(config, run_dir, 1).load()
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
    learn_start = TrainingRun(config, run_dir, 1).trainer.learn_start
    assert bad_it >= learn_start
    state, it, _ = TrainingRun(config, run_dir, 1).load()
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
    """TrainingRun.train replaced by a recorder, so a CLI that wrongly accepts input trains nothing."""
    calls = []
    monkeypatch.setattr(TrainingRun, "train", lambda self, **kw: calls.append(self.config) or 0)
    return calls


@pytest.mark.parametrize("values, needle", [
    ({"no_such_field": 1}, "no_such_field"),
    ({"batch_size": "a"}, "batch_size"),
    ({"gamma": 2}, "gamma"),
    ({"hidden": "abc"}, "hidden"),
    ({"lr_critic": float("nan")}, "lr_critic"),
    ({"lr_actor": True}, "Config.lr_actor = True: must be a finite number > 0"),
    ({"rmr_alpha": float("inf")}, "Config.rmr_alpha = inf: must be a finite number"),
    ({"select_episodes": -1}, "Config.select_episodes = -1: must be an integer >= 0"),
    ({"predictor_updates": 0}, "Config.predictor_updates = 0: must be an integer >= 1"),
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
    ({"positive_tries": 0}, "Config.positive_tries = 0: must be an integer >= 1"),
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
    (lambda d: evaluate_run(d, -5), "episodes = -5: must be an integer >= 1"),
    (lambda d: evaluate_run(d, 10, seed=-1), "seed = -1: must be an integer >= 0"),
    (lambda d: TrainingRun(make_config("quick", "ce"), d, 0), "seeds = 0: must be an integer >= 1"),
    (lambda d: TrainingRun(make_config("quick", "ce"), d, 2, 1.5), "seed = 1.5: must be an integer >= 0"),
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
    monkeypatch.setattr(TrainingRun, "train", bug)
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
    run = TrainingRun(tiny_config("ddpg", select_episodes=4), str(tmp_path), 2)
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
    assert TrainingRun(config, full, 2).train(log=quiet) == 0
    assert TrainingRun(config, cut, 2).train(log=quiet, max_chunks=1) == 0
    first_checkpoint = Path(cut, CHECKPOINT).read_bytes()
    assert TrainingRun(config, cut, 2).train(resume=True, log=quiet) == 0
    with open(os.path.join(cut, CHECKPOINT), "wb") as f:
        f.write(first_checkpoint)  # best.msgpack is now a chunk ahead of the checkpoint
    assert TrainingRun(config, cut, 2).train(resume=True, log=quiet) == 0
    assert read_rows(cut) == read_rows(full)
    assert Path(cut, BEST).read_bytes() == Path(full, BEST).read_bytes()


@pytest.fixture(scope="module")
def saved_run(tmp_path_factory):
    """A run directory with a real checkpoint (of a fresh state: no training needed)."""
    run_dir = str(tmp_path_factory.mktemp("saved") / "run")
    run = TrainingRun(tiny_config("ddpg"), run_dir, 1)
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
    with TrainingRun.open(saved_run).exclusive():  # a first trainer holds it
        with pytest.raises(RunError, match="is being trained by another process"):
            TrainingRun.open(saved_run).train(resume=True)
        assert cli.main(["train", "--resume", saved_run]) == 2
        one_line_error(capsys, "is being trained by another process")
    with TrainingRun.open(saved_run).exclusive():  # released when the first one ends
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
    # Checkpoints written before `TrainState.explorer_acts` (explorer_choice "step", which
    # only records it) lack the field; they load with it False, the rest unchanged.
    run_dir = copy_run(saved_run, str(tmp_path / "old"))
    path = os.path.join(run_dir, CHECKPOINT)
    raw = serialization.msgpack_restore(Path(path).read_bytes())
    del raw["state"]["explorer_acts"]
    with open(path, "wb") as f:
        f.write(serialization.msgpack_serialize(raw))
    config, seeds, seed = read_config(run_dir)
    old, it, _ = TrainingRun(config, run_dir, seeds, seed).load()
    new, _, _ = TrainingRun(config, saved_run, seeds, seed).load()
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
    run = TrainingRun(config, run_dir, seeds, seed)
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
        done = subprocess.run([sys.executable, "-m", "hfojax.golden", str(target)],
                              capture_output=True, text=True, env=ENV, timeout=120)
        assert done.returncode == 2, done
        err = done.stderr.strip().splitlines()
        assert len(err) == 1 and str(target) in err[0], err
        assert done.stdout == ""


def test_fewer_seeds_share_the_first_keys_of_more(tmp_path):
    # `train --help`: seed i of N trains from split(PRNGKey(SEED), N)[i], so a 2-seed run
    # repeats the keys of reproduce's first 2 rounds, and --seed 1 is another key.
    config = make_config("quick", "ce", **TINY)
    keys = {(n, s): np.asarray(TrainingRun(config, str(tmp_path), n, s).keys()) for n, s in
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
