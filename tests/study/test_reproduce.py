"""`hfojax reproduce` end to end on a tiny config (apart from tests/test_cli.py, so that
the two modules' trainings run in two test workers)."""

import json
import os
from pathlib import Path

import pytest

from hfojax import cli
from hfojax.learner.presets import make_config
from hfojax.runs.config_record import platform
from hfojax.runs.files import exclusive
from hfojax.runs.progress import fmt_time
from hfojax.runs.run import Run
from hfojax.study.fifo_prefix import FIFO_PREFIX_META
from hfojax.study.reproduce import _iterations_trained
from hfojax.study.workers import StudyClock
from tests.tiny_runs import TINY, metrics_without_wall_time, sets

REPRODUCE_TINY = ["--rounds", "1", "--episodes", "10", *sets({**TINY, "train_iters": 40})]


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("repro") / "quick")
    assert cli.main(["reproduce", "--out", out, "--jobs", "1", *REPRODUCE_TINY]) == 0
    return out


def test_reproduce_one_round(reproduced):
    out = reproduced
    table = json.loads(Path(out, "table1.json").read_text())
    assert set(table["agents"]) == {"ddpg", "ce", "ce-rmr", "ddpg-shaped"}
    assert table["agents"]["ce-rmr"]["paper_mean"] == pytest.approx(0.978)
    best = table["agents"]["ce-rmr"]["best"]  # the quick preset's selection
    assert len(best["success_rate"]) == 1 and best["selected_iteration"] == [40]
    assert "| best kept |" in Path(out, "table1.md").read_text()
    wall = [float(line.rsplit(",", 1)[1]) for line in  # metrics.csv's last column: wall_s
            Path(out, "ce-rmr", "metrics.csv").read_text().splitlines()[1:]]
    assert table["agents"]["ce-rmr"]["train_wall_s"] == max(wall) > 0
    # where each agent trained: the CPU kind and JAX's version move the numbers
    assert table["agents"]["ce-rmr"]["train_platforms"] == [platform()]
    assert f"Trained on: {platform()} (" in Path(out, "table1.md").read_text()
    # no goal, so CE + RMR's replay stayed FIFO's: CE started at its end (tests/test_fifo_prefix.py)
    assert [table["agents"][a]["fifo_prefix_iterations"] for a in ("ce", "ce-rmr")] == [40, 0]
    assert table["agents"]["ce"]["success_rate"] == table["agents"]["ce-rmr"]["success_rate"]
    assert ("DDPG + CE started at iteration 40 of DDPG + CE + RMR's run"
            in Path(out, "table1.md").read_text())
    # CE holds the prefix's state now: CE + RMR's copy is gone, its record stays
    assert sorted(n for n in os.listdir(Path(out, "ce-rmr")) if n.startswith("fifo_prefix")) == [
        FIFO_PREFIX_META]
    for name in ("table1.md", "fig4_reward.png", "fig5_curiosity.png", "success_rate.png"):
        assert os.path.getsize(os.path.join(out, name)) > 0


def test_table_gives_training_goals_first_goals_and_the_departures(reproduced):
    table = json.loads(Path(reproduced, "table1.json").read_text())
    text = Path(reproduced, "table1.md").read_text()
    for agent, r in table["agents"].items():
        metrics = [line.split(",") for line in
                   Path(reproduced, agent, "metrics.csv").read_text().splitlines()]
        goals = metrics[0].index("goals")
        assert r["training_goals"] == [sum(int(row[goals]) for row in metrics[1:])]
        assert len(r["first_goal_iteration"]) == 1
    assert "| agent | first training goal, iteration per round | training goals per round |" in text
    # the quick preset's curiosity error leaves out what a turn changes: a departure, named
    fields = {d[0]: d for d in table["departures"]["ce-rmr"]}
    assert fields["novelty_features"][1:3] == ["unturned", "all"]
    assert "novelty_features" not in {d[0] for d in table["departures"]["ddpg"]}  # no curiosity
    assert "| `novelty_features` | 'unturned' | 'all' | DDPG + CE; DDPG + CE + RMR |" in text
    assert "--set novelty_features=all" in text


@pytest.mark.parametrize("preset", ["quick", "long"])
def test_presets_train_a_few_iterations(preset, tmp_path):
    out = str(tmp_path / preset)
    assert cli.main(["train", "--preset", preset, "--agent", "ce-rmr", "--out", out, "--seeds", "1",
                     *sets({**TINY, "train_iters": 40, "hidden": [16]})]) == 0
    config = json.loads(Path(out, "config.json").read_text())["config"]
    assert config["preset"] == preset and config["novelty_features"] == "unturned"
    assert config["learner"] == "mp-dqn" and config["positive_fraction"] == 0.25


def test_reproduce_in_worker_processes_gives_the_same_numbers(reproduced, tmp_path, capsys):
    out = str(tmp_path / "jobs")
    assert cli.main(["reproduce", "--out", out, "--jobs", "2", "--agents", "ddpg", "ce",
                     "ce-rmr", *REPRODUCE_TINY]) == 0
    out_text = capsys.readouterr().out
    assert "[ce] " in out_text  # the workers' progress lines, named
    assert "(all training: ETA " in out_text
    assert "[ce]    starts at iteration 40 of " in out_text  # once CE + RMR's prefix was final
    for agent in ("ddpg", "ce", "ce-rmr"):
        assert (metrics_without_wall_time(os.path.join(out, agent))
                == metrics_without_wall_time(os.path.join(reproduced, agent)))
    jobs_table = json.loads(Path(out, "table1.json").read_text())["agents"]
    table = json.loads(Path(reproduced, "table1.json").read_text())["agents"]
    assert jobs_table["ce"]["success_rate"] == table["ce"]["success_rate"]


def test_the_long_study_goes_on_from_the_quick_ones_runs_to_the_same_numbers(reproduced,
                                                                            tmp_path, capsys):
    """--preset long --extend: each agent's quick run (40 iterations here) goes on to long's
    length (80), the same metrics as long trained from iteration 0; quick's files unchanged."""
    longer = ["--preset", "long", "--jobs", "1", "--agents", "ce", "ce-rmr", "--rounds", "1",
              "--episodes", "10", *sets({**TINY, "train_iters": 80})]
    before = {a: metrics_without_wall_time(os.path.join(reproduced, a)) for a in ("ce", "ce-rmr")}
    extended, fresh = str(tmp_path / "extended"), str(tmp_path / "fresh")
    assert cli.main(["reproduce", "--out", extended, "--extend", reproduced, *longer]) == 0
    assert "[ce-rmr] goes on from iteration 40 of " in capsys.readouterr().out
    # what the clock counts as done before an agent starts: the iterations its run holds
    assert [_iterations_trained(os.path.join(extended, a)) for a in ("ce", "ce-rmr")] == [80, 80]
    assert _iterations_trained(os.path.join(reproduced, "ce")) == 40
    assert _iterations_trained(str(tmp_path / "none")) == 0
    assert cli.main(["reproduce", "--out", fresh, *longer]) == 0
    for agent in ("ce", "ce-rmr"):
        assert (metrics_without_wall_time(os.path.join(extended, agent))
                == metrics_without_wall_time(os.path.join(fresh, agent)))
        assert metrics_without_wall_time(os.path.join(reproduced, agent)) == before[agent]
    table = json.loads(Path(extended, "table1.json").read_text())
    assert table["extends"] == {"study": reproduced, "iterations": {"ce": 40, "ce-rmr": 40}}
    fresh_table = json.loads(Path(fresh, "table1.json").read_text())
    assert table["agents"]["ce"]["success_rate"] == fresh_table["agents"]["ce"]["success_rate"]
    assert "went on from its run in " in Path(extended, "table1.md").read_text()
    # a study of another learner is refused in one line, before anything is trained
    assert cli.main(["reproduce", "--out", str(tmp_path / "other"), "--extend", reproduced,
                     *longer, "--set", "gamma=0.98"]) == 2
    err = capsys.readouterr().err.strip()
    assert "is not a shorter run of this study's ce" in err and "gamma: 0.99 -> 0.98" in err
    assert len(err.splitlines()) == 1


@pytest.mark.parametrize("how", ["set", "config"])
def test_reproduce_refuses_a_run_directory_of_another_config(how, reproduced, tmp_path, capsys):
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({"gamma": 0.98}))  # a field that REPRODUCE_TINY's --set leaves
    change = ["--set", "gamma=0.98"] if how == "set" else ["--config", str(cfg)]
    assert cli.main(["reproduce", "--out", reproduced, "--jobs", "1", "--agents", "ddpg",
                     *REPRODUCE_TINY, *change]) == 2
    err = capsys.readouterr().err.strip()
    assert "gamma: 0.99 -> 0.98" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("argv, needle", [
    (["--set", 'agent="ddpg"'], "agent is chosen on its own"),
    (["--set", 'preset="paper"'], "preset is chosen on its own"),
    (["--devices", "99"], "--devices 99: must be in [1, "),  # before any worker starts
    (["--set", "gamma=2"], "Config.gamma = 2"),
])
def test_reproduce_refuses_bad_arguments_in_one_line_before_writing(argv, needle, tmp_path,
                                                                    capsys):
    out = tmp_path / "out"
    assert cli.main(["reproduce", "--out", str(out), *argv]) == 2
    captured = capsys.readouterr()
    assert needle in captured.err and len(captured.err.strip().splitlines()) == 1
    assert not captured.out and not out.exists()


def test_reproduce_refuses_run_directories_another_process_trains(tmp_path, capsys):
    """A second `reproduce` into the same --out: each worker meets the first one's lock
    (held here) and says so in one line; the study stops with the worker's exit code."""
    out = tmp_path / "twice"
    held = [Run(make_config("quick", a, **TINY), str(out / a), 1) for a in ("ddpg", "ce")]
    for run in held:
        os.makedirs(run.run_dir)
    with exclusive(held[0].run_dir), exclusive(held[1].run_dir):
        assert cli.main(["reproduce", "--out", str(out), "--jobs", "2", "--agents", "ddpg", "ce",
                         *REPRODUCE_TINY]) == 2
    captured = capsys.readouterr()
    assert "stopped with exit code 2" in captured.err and len(captured.err.splitlines()) == 1
    refused = [ln for ln in captured.out.splitlines() if "being trained by another process" in ln]
    assert refused and refused[0].startswith(("[ddpg] error: ", "[ce] error: "))
    assert "Traceback" not in captured.out
    assert not any(os.listdir(run.run_dir) for run in held)  # nothing written


def record(agent, it, total, eta_s):
    return {"agent": agent, "iteration": it, "total": total, "episodes": 9, "goal_rate": 0.0,
            "epsilon": 1.0, "episodes_per_s": 1.0, "eta_s": eta_s}


def test_study_clock_adds_the_waiting_agents_to_the_running_ones_eta():
    clock = StudyClock({"ce": 100, "ce-rmr": 100, "ddpg": 50, "ddpg-shaped": 50}, workers=2)
    clock.start("ce")
    clock.start("ce-rmr")
    assert clock.eta(record("ce", 50, 100, 3600)) is None  # ce-rmr has not reported yet
    # 2 h for 100 units of cost to go: each waiting agent (50 units) takes 1 h after them
    assert clock.eta(record("ce-rmr", 50, 100, 3600)) == 7200
    assert clock.line(record("ce-rmr", 50, 100, 3600)).endswith("(all training: ETA 2h00m)")
    clock.finish("ce")
    clock.start("ddpg")
    assert clock.eta(record("ce-rmr", 60, 100, 3600)) is None  # ddpg has not reported
    # ddpg-shaped follows ddpg (30 s) on its worker and ends before ce-rmr (1 h)
    assert clock.eta(record("ddpg", 10, 100, 30)) == 3600
    assert StudyClock({"ce": 1}, 1).eta(record("ce", 0, 1, 60)) is None  # one agent: its own
    # CE waits with 60 of its 100 units done in CE + RMR's FIFO prefix: 40 units, 48 min
    clock = StudyClock({"ce": 100, "ce-rmr": 100, "ddpg": 100}, workers=2,
                       head_start=lambda agent: 0.6 if agent == "ce" else 0.0)
    clock.start("ce-rmr")
    clock.start("ddpg")
    assert clock.eta(record("ddpg", 50, 100, 3600)) is None
    # 100 units to go (50 + 50) in 2 h: ce's 40 take 48 min once a worker frees at 1 h
    assert clock.eta(record("ce-rmr", 50, 100, 3600)) == pytest.approx(3600 + 48 * 60)


def test_a_workers_records_are_json_and_its_other_lines_text():
    import io
    import queue

    from hfojax.study.workers import _pump

    records = queue.Queue()
    _pump(io.StringIO('{"progress": {"agent": "ce"}}\n{"line": "== DDPG + CE"}\nwarning: x\n'
                      '{"other": 1}\n'), "ce", records)
    got = [records.get() for _ in range(4)]
    assert got == [("ce", {"progress": {"agent": "ce"}}), ("ce", {"line": "== DDPG + CE"}),
                   ("ce", {"line": "warning: x"}), ("ce", {"line": '{"other": 1}'})]


def test_fmt_time():
    assert [fmt_time(s) for s in (0, 59, 61, 3599, 3600, 7325)] == [
        "0m00s", "0m59s", "1m01s", "59m59s", "1h00m", "2h02m"]
