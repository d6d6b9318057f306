"""The `hfojax` command end to end on a tiny config, and its one-line errors."""

import contextlib
import json
import os
from pathlib import Path

import pytest

from hfojax import cli
from hfojax.runs import config_record
from hfojax.study.report import read_metrics
from hfojax.runs.files import BEST, CHECKPOINT, METRICS

from experiments import exploiter_diagnosis, replay_composition, selection_curves, take_off
from tests.tiny_runs import TINY, metrics_without_wall_time, sets


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("run") / "ce")
    assert cli.main(["train", "--agent", "ce-rmr", "--seeds", "2", "--out", out, *sets(TINY)]) == 0
    return out


def test_train_writes_run_directory(trained, capsys):
    for name in ("config.json", METRICS, CHECKPOINT):
        assert os.path.exists(os.path.join(trained, name))
    with open(os.path.join(trained, METRICS)) as f:
        rows = f.read().splitlines()
    assert len(rows) == 1 + 2 * 2  # header + 2 chunks x 2 seeds


def test_resume_continues_to_the_same_numbers(trained, tmp_path, capsys):
    # An uninterrupted run of 120 iterations equals 80 + resume to 120.
    longer = {**TINY, "train_iters": 120}
    full = str(tmp_path / "full")

    def episodes_done(out):  # of the last progress line: since iteration 0, resumed or not
        return int(out.strip().splitlines()[-1].split("  episodes ")[1].split()[0])

    assert cli.main(["train", "--agent", "ce-rmr", "--seeds", "2", "--out", full,
                     *sets(longer)]) == 0
    full_episodes = episodes_done(capsys.readouterr().out)
    # the run says where it ran; a resume elsewhere is noted and recorded (here: faked)
    config_path = os.path.join(trained, "config.json")
    with open(config_path) as f:
        meta = json.load(f)
    assert meta["platform"] == config_record.platform()
    with open(config_path, "w") as f:
        json.dump({**meta, "platform": "cpu:cpu:64 cores"}, f)
    assert cli.main(["train", "--resume", trained, "--set", "train_iters=120"]) == 0
    out = capsys.readouterr().out
    assert f"ran on cpu:cpu:64 cores up to iteration 80; on {config_record.platform()}" in out
    with open(config_path) as f:
        meta = json.load(f)
    assert meta["platform"] == "cpu:cpu:64 cores" and meta["platform_changes"] == [
        {"iteration": 80, "platform": config_record.platform()}]
    assert episodes_done(out) == full_episodes > 0
    assert metrics_without_wall_time(full) == metrics_without_wall_time(trained)
    with open(os.path.join(trained, METRICS)) as f:  # wall_s sums the resumed run's time
        walls = [float(line.split(",")[-1]) for line in f.read().splitlines()[1:]]
    assert walls == sorted(walls) and walls[-1] > walls[-3] > 0
    # the selection's best actors too (the quick preset keeps one per seed)
    assert Path(full, BEST).read_bytes() == Path(trained, BEST).read_bytes()
    assert json.loads(Path(trained, "config.json").read_text())["config"]["train_iters"] == 120


def test_resume_refuses_to_shorten_a_run(trained, capsys):
    assert cli.main(["train", "--resume", trained, "--set", "train_iters=40"]) == 2
    err = capsys.readouterr().err.strip()
    assert "cannot be shortened" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("how", ["set", "config"])
def test_resume_refuses_a_changed_config(how, trained, tmp_path, capsys):
    """--config's fields count on resume as --set's do (they were once ignored there)."""
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({"batch_size": 32}))
    change = ["--set", "batch_size=32"] if how == "set" else ["--config", str(cfg)]
    assert cli.main(["train", "--resume", trained, *change]) == 2
    err = capsys.readouterr().err.strip()
    assert "batch_size: 16 -> 32" in err and len(err.splitlines()) == 1


def test_evaluate_and_render(trained, tmp_path, capsys):
    assert cli.main(["evaluate", trained, "--episodes", "10"]) == 0
    result = json.loads(Path(trained, "evaluation.json").read_text())
    assert len(result["success_rate"]) == 2
    assert cli.main(["evaluate", trained, "--episodes", "10", "--model", "best"]) == 0
    best = json.loads(Path(trained, "evaluation_best.json").read_text())
    assert best["model"] == "best" and len(best["success_rate"]) == 2
    assert all(i > 0 and i % TINY["chunk_iters"] == 0 for i in best["selected_iteration"])
    assert "kept at iteration" in capsys.readouterr().out
    gif = str(tmp_path / "agent.gif")
    assert cli.main(["render", trained, "--episodes", "1", "--out", gif]) == 0
    assert os.path.getsize(gif) > 1000
    assert capsys.readouterr().out.strip().endswith(" frames, 1 episode)")
    assert cli.main(["render", trained, "--episodes", "1", "--model", "best", "--out", gif]) == 0
    assert os.path.getsize(gif) > 1000
    assert cli.main(["render", trained, "--seed-index", "2", "--out", gif]) == 2
    assert "--seed-index 2 is not in [0, 1]" in capsys.readouterr().err
    # a wrong --out is refused before any episode is played
    assert cli.main(["render", trained, "--out", str(tmp_path / "agent.txt")]) == 2
    assert "must name a .gif file" in capsys.readouterr().err
    assert cli.main(["render", trained, "--out", str(tmp_path / "no" / "agent.gif")]) == 2
    assert f"no directory {tmp_path / 'no'}" in capsys.readouterr().err


def test_mp_dqn_run_keeps_evaluates_and_renders_its_best(tmp_path, capsys):
    out = str(tmp_path / "mp")
    assert cli.main(["train", "--agent", "ddpg", "--seeds", "1", "--out", out,
                     *sets({**TINY, "learner": "mp-dqn", "epsilon_schedule": "paper"})]) == 0
    assert cli.main(["evaluate", out, "--episodes", "4", "--model", "best"]) == 0
    assert len(json.loads(Path(out, "evaluation_best.json").read_text())["success_rate"]) == 1
    gif = str(tmp_path / "mp.gif")
    assert cli.main(["render", out, "--episodes", "1", "--model", "best", "--out", gif]) == 0
    assert os.path.getsize(gif) > 1000


def test_exploiter_diagnosis_reads_a_run(trained, capsys):
    diagnosis = exploiter_diagnosis
    lines = diagnosis.main([trained, "--seeds", "1", "--episodes", "4"])
    assert [line["seed"] for line in lines] == [1]
    line = json.loads(capsys.readouterr().out.strip())
    assert line == lines[0]
    assert line["replay_size"] > 0 and 0.0 <= line["positive_share"] <= 1.0
    assert sum(line["greedy_kinds_on_replay"].values()) == min(line["replay_size"], 4096)
    assert 4 <= sum(line["greedy_kinds"].values()) <= 4 * 31  # 4 episodes of at most 31 steps
    assert 0.0 <= line["goal_rate"] <= 1.0
    assert set(line["explorer_in_episode"]) == {"intrinsic", "intrinsic_return", "q"}
    assert set(line["q_actions_zero"]) == {"stored", "greedy", "scripted", "scripted_preferred",
                                           "greedy_kinds", "own_kick", "kick_direction_error"}
    assert 0.0 <= line["q_actions_zero"]["kick_direction_error"] <= 180.0
    assert sum(line["q_actions_zero"]["greedy_kinds"].values()) <= 4096
    with pytest.raises(SystemExit) as exit_info:
        diagnosis.main([trained, "--seeds", "2"])
    assert exit_info.value.code == 2
    assert "--seeds: 2 is not in [0, 1]" in capsys.readouterr().err


def test_selection_curves_read_a_run(trained, tmp_path, capsys):
    curves = selection_curves
    png = str(tmp_path / "curves.png")
    lines = curves.main([trained, "--last", "2", "--until", "40", "--png", png])
    assert [(line["seed"], line["curve_iterations"], line["iterations"]) for line in lines] == [
        (0, [40], 40), (1, [40], 40)]
    assert all(line["best"] == max(line["curve"]) for line in lines)
    assert len(capsys.readouterr().out.strip().splitlines()) == 2
    assert os.path.getsize(png) > 1000
    # another column of metrics.csv, one value per chunk, here on a log scale (the run
    # is the module's: other tests may have trained it on past 80 iterations)
    episodes = curves.main([trained, "--column", "episodes", "--log-y", "--until", "80",
                            "--png", png])
    assert [line["curve_iterations"] for line in episodes] == [[40, 80], [40, 80]]
    assert all(min(line["curve"]) >= 1 for line in episodes)
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_info:
        curves.main([trained, "--log-y"])
    assert exit_info.value.code == 2
    assert "--log-y: only with a --column other than select_success" in capsys.readouterr().err


def test_take_off_reads_a_run(trained, capsys):
    lines = take_off.main([trained, "--kicks", "1", "--until", "80"])
    assert [(line["seed"], line["iterations"], len(line["kicks"])) for line in lines] == [
        (0, 80, 2), (1, 80, 2)]
    for line in lines:  # the first chunk with a kick, or none
        chunks = [40 * (i + 1) for i, k in enumerate(line["kicks"]) if k >= 1]
        assert line["take_off_iteration"] == (chunks[0] if chunks else None)
        assert line["select_best"] >= line["select_last"] >= 0
        assert line["select_best"] >= line["select_mean"] >= 0
        assert line["select_collapses"] == [] or line["select_first_half_iteration"] is not None
    assert len(capsys.readouterr().out.strip().splitlines()) == 2
    # --since counts the later chunk alone; the take-off is still looked for from the start
    after = take_off.main([trained, "--kicks", "1", "--since", "40",
                                                        "--until", "80"])
    for line, whole in zip(after, lines):
        assert len(line["kicks"]) == 1 and line["kicks"][0] == whole["kicks"][1]
        assert line["goals"] == line["goals_last_chunk"] == whole["goals_last_chunk"]
        assert line["take_off_iteration"] == whole["take_off_iteration"]
    # an empty window says which one, without an "up to" when --until is not given
    with pytest.raises(SystemExit, match=r"no metrics rows after iteration 100000$"):
        take_off.main([trained, "--since", "100000"])


def test_take_off_finds_the_selections_collapses():
    collapses = take_off.collapses
    its = [1000, 2000, 3000, 4000, 5000, 6000]
    # below 0.1 before the first 0.5 is not a collapse; after it, each such chunk is
    assert collapses(its, [0.0, 0.6, 0.05, 0.9, 0.0, 0.5]) == (2000, [3000, 5000])
    assert collapses(its, [0.0, 0.4, 0.05, 0.3, 0.0, 0.2]) == (None, [])
    assert collapses(its, [0.5, 0.1, 0.2, 0.9, 0.95, 0.8]) == (1000, [])


@pytest.mark.parametrize("argv, needle", [
    (["train", "--agent", "nope", "--out", "x"], "invalid choice"),
    (["evaluate", "/nonexistent/run"], "no run directory"),
    (["train", "--out", "x", "--set", "gamma=2"], "Config.gamma"),
    (["train", "--out", "x", "--set", "no_such_field=1"], "unknown config field"),
])
def test_bad_input_is_one_line_and_non_zero(argv, needle, capsys):
    argparse_error = "invalid choice" in needle or "unknown config" in needle
    with pytest.raises(SystemExit) if argparse_error else contextlib.nullcontext():
        code = cli.main(argv)
        assert code != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert needle in err[-1]
    assert not any("Traceback" in line for line in err)


@pytest.mark.parametrize("name, model", [(CHECKPOINT, "last"), (BEST, "best")])
def test_corrupt_checkpoint_is_reported(trained, tmp_path, capsys, name, model):
    broken = tmp_path / "broken"
    broken.mkdir()
    for kept in ("config.json", METRICS):
        (broken / kept).write_bytes(Path(trained, kept).read_bytes())
    blob = Path(trained, name).read_bytes()
    (broken / name).write_bytes(blob[: len(blob) // 2])
    assert cli.main(["evaluate", str(broken), "--model", model]) == 2
    err = capsys.readouterr().err.strip()
    assert "corrupt or truncated" in err and len(err.splitlines()) == 1


def test_best_model_of_a_run_without_selection_is_an_error(tmp_path, capsys):
    out = str(tmp_path / "noselect")
    assert cli.main(["train", "--agent", "ddpg", "--out", out,
                     *sets({**TINY, "train_iters": 40, "select_episodes": 0})]) == 0
    assert not os.path.exists(os.path.join(out, BEST))
    assert cli.main(["evaluate", out, "--episodes", "4", "--model", "best"]) == 2
    err = capsys.readouterr().err.strip()
    assert "keeps no best model (Config.select_episodes = 0)" in err
    assert len(err.splitlines()) == 1


def test_replay_composition_counts_a_fifo_rings_goal_episodes(tmp_path, capsys, monkeypatch):
    # Every step plays the scripted agent (a test double for the learner's actions), which
    # scores within a few episodes. A ring of 600 memories over 8 episodes holds 75
    # iterations of them, each stored 151 (staging_window) late: at 320, those of
    # iterations 95 to 169, so at most the goals of the chunks to 160 and to 240.
    import jax.numpy as jnp

    from hfojax.learner.train import Learner

    monkeypatch.setattr(Learner, "_act", lambda self, state, key, it: (
        exploiter_diagnosis.scripted_actions(self.config, state.obs),
        jnp.ones(self.config.n_envs, bool)))
    out = str(tmp_path / "scripted")
    cfg = {**TINY, "frames_per_trial": 150, "untouched_time": 100, "train_iters": 320,
           "chunk_iters": 80, "replay_capacity": 600}
    assert cli.main(["train", "--agent", "ddpg", "--out", out, *sets(cfg)]) == 0
    [line] = replay_composition.main([out])
    goals = [int(r["goals"]) for r in read_metrics(out)[0]]
    assert line["window_iterations"] == 75
    assert line["goals_in_window"] == goals[1] + goals[2]
    assert 0 < line["goal_episodes"] <= goals[1] + goals[2]


def test_replay_composition_reads_a_runs_checkpoint(trained, capsys):
    script = replay_composition
    lines = script.main([trained, "--bands", "30", "60"])
    assert [line["seed"] for line in lines] == [0, 1]
    for line in lines:
        assert 0 < line["stored"] and list(line["steps_before_goal"]) == ["0-29", "30-59", "60+"]
        assert line["failures"] + sum(line["steps_before_goal"].values()) == pytest.approx(1, abs=1e-3)
        assert (line["goal_mean_return"] is None) == (line["failures"] == 1)
        # 2,000 memories / 8 episodes: a window of 250 iterations, longer than the run
        assert line["window_iterations"] == 250
        goals = sum(int(r["goals"]) for r in read_metrics(trained)[line["seed"]])
        assert line["goal_episodes"] <= line["goals_in_window"] == goals
    assert len(capsys.readouterr().out.strip().splitlines()) == 2
    with pytest.raises(SystemExit) as exit_info:
        script.main([trained + "_missing"])
    assert exit_info.value.code == 2
    assert "no run directory" in capsys.readouterr().err
