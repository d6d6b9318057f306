"""`hfojax reproduce` end to end on a tiny config (apart from tests/test_cli.py, so that
the two modules' trainings run in two test workers)."""

import json
import os
from pathlib import Path

import pytest

from hfojax import cli
from tiny_runs import TINY, metrics_without_wall_time, sets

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
    for name in ("table1.md", "fig4_reward.png", "fig5_curiosity.png", "success_rate.png"):
        assert os.path.getsize(os.path.join(out, name)) > 0


def test_reproduce_in_worker_processes_gives_the_same_numbers(reproduced, tmp_path, capsys):
    out = str(tmp_path / "jobs")
    assert cli.main(["reproduce", "--out", out, "--jobs", "2", "--agents", "ddpg", "ce",
                     *REPRODUCE_TINY]) == 0
    assert "[ce] " in capsys.readouterr().out  # the workers' progress lines, named
    for agent in ("ddpg", "ce"):
        assert (metrics_without_wall_time(os.path.join(out, agent))
                == metrics_without_wall_time(os.path.join(reproduced, agent)))
    jobs_table = json.loads(Path(out, "table1.json").read_text())["agents"]
    table = json.loads(Path(reproduced, "table1.json").read_text())["agents"]
    assert jobs_table["ce"]["success_rate"] == table["ce"]["success_rate"]


def test_reproduce_refuses_a_run_directory_of_another_config(reproduced, capsys):
    assert cli.main(["reproduce", "--out", reproduced, "--jobs", "1", "--agents", "ddpg",
                     *REPRODUCE_TINY, "--set", "batch_size=32"]) == 2
    err = capsys.readouterr().err.strip()
    assert "batch_size: 16 -> 32" in err and len(err.splitlines()) == 1
