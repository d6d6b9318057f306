"""`hfojax reproduce` of a preset with per-agent lengths (a tiny one, registered here) and
the report's columns for RMR in its own role: the first iteration of selection success
>= 0.5, the replay's positive-return share, and RMR less FIFO."""

import json
from pathlib import Path

import jax
import numpy as np
import pytest

from hfojax import cli
from hfojax.learner import presets
from hfojax.runs.run import Run
from hfojax.study.reproduce import _first_select_iteration, _iterations_trained
from hfojax.study.report import table_markdown

LENGTHS = {"ddpg": 40, "ce": 80, "ce-rmr": 80}
WHY = "tiny lengths per agent, for the test"


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A two-round study of `tiny` with its own length per agent (as `long` has)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setitem(presets.PRESETS, "tiny-per-agent", presets.PRESETS["tiny"])
        mp.setitem(presets.PRESET_AGENTS, "tiny-per-agent",
                   {a: {"train_iters": n} for a, n in LENGTHS.items()})
        mp.setitem(presets.PRESET_AGENT_REASONS, "tiny-per-agent", {"train_iters": WHY})
        out = str(tmp_path_factory.mktemp("per_agent") / "study")
        assert cli.main(["reproduce", "--preset", "tiny-per-agent", "--out", out, "--jobs", "1",
                         "--rounds", "2", "--episodes", "10", "--agents", *LENGTHS,
                         "--set", "positive_fraction=0"]) == 0
    return out


def test_each_agent_trains_to_its_own_length_and_its_departure_is_listed(study):
    assert {a: _iterations_trained(str(Path(study, a))) for a in LENGTHS} == LENGTHS
    table = json.loads(Path(study, "table1.json").read_text())
    for agent, n in LENGTHS.items():
        assert table["agents"][agent]["train_env_steps"] == n * presets.PRESETS["tiny"]["n_envs"]
        found = {d[0]: d for d in table["departures"][agent]}
        assert found["train_iters"][1] == n and found["train_iters"][3] == WHY
    text = Path(study, "table1.md").read_text()
    assert f"| `train_iters` | 80 | 78125 | DDPG + CE; DDPG + CE + RMR | {WHY} |" in text
    assert f"| `train_iters` | 40 | 78125 | DDPG | {WHY} |" in text


def test_the_new_columns_are_written_and_read_back(study):
    table = json.loads(Path(study, "table1.json").read_text())
    for agent in LENGTHS:
        r = table["agents"][agent]
        rows = [line.split(",") for line in Path(study, agent, "metrics.csv").read_text().splitlines()]
        column = {name: [row[rows[0].index(name)] for row in rows[1:]]
                  for name in ("seed", "iteration", "select_success")}
        expected = []
        for seed in ("0", "1"):
            reached = [int(i) for s, i, v in zip(*column.values()) if s == seed and v
                       and float(v) >= 0.5]
            expected.append(reached[0] if reached else None)
        assert r["first_select_iteration"] == expected
        # the share of positive returns in the stored part of each round's ring
        run = Run.open(str(Path(study, agent)))
        state, _, _ = run.load()
        for seed, share in enumerate(r["replay_positive_share"]):
            replay = jax.tree.map(lambda x, s=seed: x[s], state.replay)
            ret = run.learner.buffer.contents(replay)["mc_return"]
            assert share == pytest.approx(float(np.mean(ret > 0)), abs=1e-4)
    comparison = table["rmr_against_fifo"]
    rmr, fifo = table["agents"]["ce-rmr"], table["agents"]["ce"]
    for model, a, b in (("last", rmr, fifo), ("best", rmr["best"], fifo["best"])):
        less = np.subtract(a["success_rate"], b["success_rate"])
        assert comparison[model]["per_round"] == pytest.approx(less, abs=1e-4)
        assert comparison[model]["sd"] == pytest.approx(np.std(less, ddof=1), abs=1e-4)
    assert comparison["replay_positive_share"] == {"fifo": fifo["replay_positive_share"],
                                                   "rmr": rmr["replay_positive_share"]}
    text = Path(study, "table1.md").read_text()
    assert "RMR less FIFO: DDPG + CE + RMR's test success minus DDPG + CE's" in text
    assert "| round | first 0.5, FIFO | first 0.5, RMR | positive share, FIFO |" in text
    # the report reads its table1.json back (all but the departures, whose tuples JSON
    # writes as lists)
    head = "Departures from the paper's settings"
    assert text.split(head)[0] == table_markdown(table).split(head)[0]


def test_a_table1_json_written_before_the_columns_still_reads(study):
    table = json.loads(Path(study, "table1.json").read_text())
    table.pop("rmr_against_fifo")
    for r in table["agents"].values():
        r.pop("first_select_iteration"), r.pop("replay_positive_share")
    text = table_markdown(table)
    assert "| n/a | n/a |" in text and "| 0 | n/a | n/a | n/a | n/a |" in text


def test_first_select_iteration_takes_the_first_chunk_at_the_bar():
    rows = {0: [{"iteration": "40", "select_success": "0.2"},
                {"iteration": "80", "select_success": "0.5"},
                {"iteration": "120", "select_success": "0.9"}],
            1: [{"iteration": "40", "select_success": ""},
                {"iteration": "80", "select_success": "0.49"}]}
    assert _first_select_iteration(rows) == [80, None]
