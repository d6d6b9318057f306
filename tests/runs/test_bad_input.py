"""Bad input is one line on stderr, a non-zero exit and nothing written: a config, a
`--set` value, an API argument, a run directory's config.json, a `--out` that holds a run,
a file that is not a golden recording. A bug keeps its traceback."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from hfojax import cli
from hfojax.env import golden
from hfojax.errors import InputError
from hfojax.learner import evaluation
from hfojax.learner.presets import make_config
from hfojax.runs.evaluation import evaluate_run
from hfojax.runs.files import CONFIG, METRICS
from hfojax.runs.run import Run
from hfojax.study.reproduce import reproduce
from tests.runs.helpers import ENV, copied, copy_run, one_line_error, snapshot
from tests.tiny_runs import TINY, sets


@pytest.mark.parametrize("values, needle", [
    ({"no_such_field": 1}, "no_such_field"),
    ({"batch_size": "a"}, "batch_size"),
    ({"gamma": 2}, "gamma"),
    ({"hidden": "abc"}, "hidden"),
    ({"lr_critic": float("nan")}, "lr_critic"),
    ({"lr_actor": True}, "Config.lr_actor = True: must be a finite number > 0"),
    ({"rmr_alpha": float("inf")}, "Config.rmr_alpha = inf: must be a finite number"),
    ({"select_episodes": -1}, "Config.select_episodes = -1: must be an integer in [0, "),
    ({"novelty_features": "ball"},
     "Config.novelty_features = 'ball': must be one of ['all', 'unrotated', 'unturned']"),
    ({"novelty": "rnd", "novelty_features": "unrotated"},
     "Config.novelty_features = 'unrotated': must be 'all' unless novelty is 'forward'"),
    ({"n_kinds": 3.0}, "Config.n_kinds = 3.0: must be 3 or 4"),
    ({"reward_kind": True}, "Config.reward_kind = True: must be 0 (binary) or 1 (hand-crafted)"),
    ({"hidden": [True, 64]}, "Config.hidden = (True, 64): must be a non-empty tuple of positive"),
    ({"advantage_alpha": 1.0}, "Config.advantage_alpha = 1.0: must be in [0, 1)"),
    ({"explorer_extrinsic": -1}, "Config.explorer_extrinsic = -1: must be a finite number >= 0"),
    ({"positive_fraction": 1.5}, "Config.positive_fraction = 1.5: must be in [0, 1]"),
    ({"positive_fraction": 0.001},
     "Config.positive_fraction = 0.001: must be 0 or give at least one memory of the batch"),
    ({"positive_tries": 0}, "Config.positive_tries = 0: must be an integer in [1, 2147483647]"),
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
    (lambda d: evaluation.evaluation_episodes(make_config("quick", "ce"), 0),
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
