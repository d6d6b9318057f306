"""CE + RMR's FIFO prefix: CE starts where RMR's replay stops being FIFO's, and goes on
to the numbers it reaches alone (hfojax.study.fifo_prefix, `reproduce`)."""

import json
import math
import os
from pathlib import Path

import jax
import numpy as np
import pytest
from flax import serialization

from hfojax.env.params import REWARD_HAND_CRAFTED
from hfojax.errors import RunError
from hfojax.learner.presets import make_config
from hfojax.runs.config_record import platform, platforms, run_platforms
from hfojax.runs.files import CHECKPOINT, atomic_write
from hfojax.runs.run import Run
from hfojax.study.fifo_prefix import (FIFO_PREFIX, fifo_prefix_keeper, fifo_prefix_limit,
                                      fifo_prefix_reach, fifo_prefix_ready,
                                      read_fifo_prefix, share_fifo_prefix, start_from_fifo_prefix)
from tests.tiny_runs import TINY, metrics_without_wall_time

TINY_80 = {**TINY, "hidden": (16,), "predictor_hidden": (16,), "train_iters": 80}


def config(agent, **changes):
    return make_config("quick", agent, **{**TINY_80, **changes})


def keeping_fifo_prefix(run, **kwargs):
    """`run.train(**kwargs)`, keeping its FIFO prefix."""
    return run.train(after_checkpoint=fifo_prefix_keeper(run), **kwargs)


def state_leaves(run_dir):
    with open(os.path.join(run_dir, CHECKPOINT), "rb") as f:
        raw = serialization.msgpack_restore(f.read())
    return dict(jax.tree_util.tree_flatten_with_path(raw["state"])[0])


def test_ce_from_the_fifo_prefix_of_ce_rmr_goes_on_as_ce_alone(tmp_path):
    alone, rmr, ce = (str(tmp_path / d) for d in ("alone", "ce-rmr", "ce"))
    assert Run(config("ce"), alone, 2).train() == 0
    assert keeping_fifo_prefix(Run(config("ce-rmr"), rmr, 2), max_chunks=1) == 0
    assert read_fifo_prefix(rmr) == {"iteration": 40, "final": False, "limit": None}  # no goal yet
    run = start_from_fifo_prefix(rmr, config("ce"), ce)
    assert run.train(resume=True) == 0
    assert metrics_without_wall_time(ce) == metrics_without_wall_time(alone)
    assert run_platforms(ce) == [platform()]  # the prefix's platform, then its own: the same
    a, b = state_leaves(alone), state_leaves(ce)
    assert a.keys() == b.keys()
    assert all(np.array_equal(a[k], b[k]) for k in a)
    # CE + RMR trained on to its end: the prefix is its last checkpoint, and final
    assert keeping_fifo_prefix(Run(config("ce-rmr"), rmr, 2), resume=True) == 0
    assert read_fifo_prefix(rmr) == {"iteration": 80, "final": True, "limit": None}
    assert os.path.samefile(os.path.join(rmr, FIFO_PREFIX), os.path.join(rmr, CHECKPOINT))


def test_the_fifo_prefix_stops_before_a_goals_memory_can_be_examined(tmp_path):
    c = config("ce-rmr", train_iters=1000)  # replay 2,000 at 8 episodes: 250 iterations
    assert fifo_prefix_limit(c, [-1, -1]) == math.inf
    assert fifo_prefix_limit(c, [70, 50]) == 50 + 250

    def chunk(run, iteration, first_goal):  # a chunk's checkpoint (a new file), the prefix
        atomic_write(os.path.join(run.run_dir, CHECKPOINT), str(iteration).encode())
        fifo_prefix_keeper(run)(run, iteration, np.array(first_goal))
        with open(os.path.join(run.run_dir, FIFO_PREFIX)) as f:
            return read_fifo_prefix(run.run_dir), int(f.read())

    run = Run(c, str(tmp_path), 2)
    assert chunk(run, 40, [-1, -1]) == ({"iteration": 40, "final": False, "limit": None}, 40)
    assert chunk(run, 80, [50, -1]) == ({"iteration": 80, "final": False, "limit": 300}, 80)
    assert chunk(run, 280, [50, -1]) == ({"iteration": 280, "final": True, "limit": 300}, 280)  # 320 > 300
    assert chunk(run, 320, [50, 60]) == ({"iteration": 280, "final": True, "limit": 300}, 280)  # kept
    # a goal late in a chunk puts that chunk's end past the limit: the one before is final
    late = Run(c, str(tmp_path / "late"), 2)
    os.makedirs(late.run_dir)
    assert chunk(late, 360, [-1, -1]) == ({"iteration": 360, "final": False, "limit": None}, 360)
    assert chunk(late, 400, [-1, 380 - 250]) == ({"iteration": 360, "final": True, "limit": 380},
                                                 360)


def test_the_keeper_removes_a_killed_writes_temp_files_of_the_prefix(tmp_path):
    """The runs layer knows nothing of the prefix's files: the keeper removes their temp
    files that a killed writer left (here: an earlier hfojax's link), a live one's stay."""
    names = [f"{FIFO_PREFIX}.tmp", f"fifo_prefix.json.tmp{os.getpid()}", f"{CHECKPOINT}.tmp"]
    for name in names:
        (tmp_path / name).write_bytes(b"x")
    logs = []
    fifo_prefix_keeper(Run(config("ce-rmr"), str(tmp_path), 1), logs.append)
    assert sorted(os.listdir(tmp_path)) == sorted(names[1:])
    assert logs == [f"removed {FIFO_PREFIX}.tmp from {tmp_path}: a killed write's temp files"]


def test_the_fifo_prefix_reach_bounds_where_ce_will_start():
    """The study clock's head start for CE: the least iteration the prefix will reach."""
    c = config("ce-rmr", train_iters=1000)  # chunks of 40; a goal's memories: 250 iterations

    def reach(iteration, final, limit):
        return fifo_prefix_reach({"iteration": iteration, "final": final, "limit": limit}, c)

    assert reach(280, True, 300) == 280  # final: where it is
    assert reach(80, False, 300) == 280  # a goal came: the last chunk's end within the limit
    assert reach(80, False, None) == 320  # none yet: one in the next iteration, limit 330
    assert reach(960, False, None) == 1000  # the run ends first
    assert reach(360, False, 370) == 360  # never less than where it is


def test_a_fifo_prefix_needs_rmr_with_the_binary_reward_and_the_same_config(tmp_path):
    for bad in (config("ce"), config("ce-rmr", reward_kind=REWARD_HAND_CRAFTED)):
        with pytest.raises(RunError, match="keep_fifo_prefix"):
            fifo_prefix_keeper(Run(bad, str(tmp_path), 1))
    rmr = str(tmp_path / "ce-rmr")
    Run(config("ce-rmr"), rmr, 1).write_config()
    with pytest.raises(RunError, match="has no fifo_prefix.msgpack"):
        start_from_fifo_prefix(rmr, config("ce"), str(tmp_path / "ce"))
    with pytest.raises(RunError, match="without RMR, not .*lr_critic"):
        start_from_fifo_prefix(rmr, config("ce", lr_critic=1e-2), str(tmp_path / "ce"))


def test_reproduce_shares_the_prefix_only_where_ce_differs_from_ce_rmr_in_rmr_alone():
    def configs(agents, **changes):
        return {a: make_config("quick", a, **changes) for a in agents}

    assert share_fifo_prefix(configs(["ddpg", "ce", "ce-rmr", "ddpg-shaped"]))
    assert share_fifo_prefix(configs(["ce", "ce-rmr"], learner="mp-dqn"))
    assert not share_fifo_prefix(configs(["ddpg", "ce"]))
    assert not share_fifo_prefix(configs(["ce", "ce-rmr"], rmr=False))
    assert not share_fifo_prefix(configs(["ce", "ce-rmr"],
                                                   reward_kind=REWARD_HAND_CRAFTED))
    task = {"agent": "ce", "fifo_prefix_of": "nowhere"}
    assert not fifo_prefix_ready(task, {"ce", "ce-rmr"})  # CE + RMR still to go
    assert fifo_prefix_ready(task, {"ce"})  # CE + RMR ended
    assert fifo_prefix_ready({"agent": "ddpg"}, {"ddpg", "ce-rmr"})


def test_a_branch_was_trained_where_its_source_was_up_to_the_branch():
    meta = {"branched_from": {"platforms": ["A", "B"]}, "platform": "B",
            "platform_changes": [{"iteration": 9, "platform": "C"}]}
    assert platforms(meta) == ["A", "B", "C"]
    assert platforms({"platform": None}) == [None]  # older than the record


def test_ce_starts_at_the_prefix_for_another_length_never_short_of_it(tmp_path):
    rmr = str(tmp_path / "ce-rmr")
    tiny = {**TINY_80, "train_iters": 40}
    assert keeping_fifo_prefix(Run(config("ce-rmr", **tiny), rmr, 2)) == 0
    assert read_fifo_prefix(rmr)["final"]
    short, longer = str(tmp_path / "short"), str(tmp_path / "longer")
    with pytest.raises(RunError, match="Config.train_iters = 20: "):
        start_from_fifo_prefix(rmr, config("ce", **{**tiny, "train_iters": 20}), short)
    assert not os.path.exists(short)
    run = start_from_fifo_prefix(rmr, config("ce", **{**tiny, "train_iters": 80}), longer)
    assert run.train(resume=True) == 0
    meta = json.loads(Path(longer, "config.json").read_text())
    assert meta["config"]["train_iters"] == 80 and meta["branched_from"]["iteration"] == 40
    assert int(metrics_without_wall_time(longer)[-1].split(",")[2]) == 80
