"""CE + RMR's FIFO prefix: CE starts where RMR's replay stops being FIFO's, and goes on
to the numbers it reaches alone (hfojax.fifo_prefix, hfojax.runner, `reproduce`)."""

import json
import math
import os
from pathlib import Path

import jax
import numpy as np
import pytest
from flax import serialization

from hfojax import cli, reproduce
from hfojax.config import make_config
from hfojax.errors import InputError, RunError
from hfojax.params import REWARD_HAND_CRAFTED
from hfojax.fifo_prefix import fifo_prefix_limit, fifo_prefix_reach, read_fifo_prefix
from hfojax.rundir import (BEST, CHECKPOINT, FIFO_PREFIX, atomic_write, platform, platforms,
                           run_platforms)
from hfojax.runner import Run
from tiny_runs import TINY, metrics_without_wall_time, sets

TINY_80 = {**TINY, "hidden": (16,), "predictor_hidden": (16,), "train_iters": 80}


def config(agent, **changes):
    return make_config("quick", agent, **{**TINY_80, **changes})


def state_leaves(run_dir):
    with open(os.path.join(run_dir, CHECKPOINT), "rb") as f:
        raw = serialization.msgpack_restore(f.read())
    return dict(jax.tree_util.tree_flatten_with_path(raw["state"])[0])


def test_ce_from_the_fifo_prefix_of_ce_rmr_goes_on_as_ce_alone(tmp_path):
    alone, rmr, ce = (str(tmp_path / d) for d in ("alone", "ce-rmr", "ce"))
    assert Run(config("ce"), alone, 2).train() == 0
    assert Run(config("ce-rmr"), rmr, 2, keep_fifo_prefix=True).train(max_chunks=1) == 0
    assert read_fifo_prefix(rmr) == {"iteration": 40, "final": False, "limit": None}  # no goal yet
    run = Run.from_fifo_prefix(rmr, config("ce"), ce)
    # and CE branched into CE + RMR (the FIFO buffer read as RMR's) at the prefix
    to_rmr = Run.branch(ce, config("ce-rmr"), str(tmp_path / "to-rmr"))
    assert run.train(resume=True) == 0
    assert metrics_without_wall_time(ce) == metrics_without_wall_time(alone)
    assert run_platforms(ce) == [platform()]  # the prefix's platform, then its own: the same
    a, b = state_leaves(alone), state_leaves(ce)
    assert a.keys() == b.keys()
    assert all(np.array_equal(a[k], b[k]) for k in a)
    # a branch of CE + RMR without RMR reads its buffer as FIFO's, so here, with no
    # memory kept yet, it goes on as CE alone too
    branch = str(tmp_path / "branch")
    assert Run.branch(rmr, config("ce"), branch).train(resume=True) == 0
    assert metrics_without_wall_time(branch) == metrics_without_wall_time(alone)
    assert json.loads(Path(branch, "config.json").read_text())["branched_from"]["changes"] \
        == ["agent: 'ce-rmr' -> 'ce'", "rmr: True -> False"]
    # CE + RMR trained on to its end: the prefix is its last checkpoint, and final
    assert Run(config("ce-rmr"), rmr, 2, keep_fifo_prefix=True).train(resume=True) == 0
    assert read_fifo_prefix(rmr) == {"iteration": 80, "final": True, "limit": None}
    assert os.path.samefile(os.path.join(rmr, FIFO_PREFIX), os.path.join(rmr, CHECKPOINT))
    # which CE branched into RMR at the prefix goes on to, RMR's counters counting from 0
    assert to_rmr.train(resume=True) == 0
    assert metrics_without_wall_time(to_rmr.run_dir) == metrics_without_wall_time(rmr)
    a, b = state_leaves(rmr), state_leaves(to_rmr.run_dir)
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    assert json.loads(Path(to_rmr.run_dir, "config.json").read_text())["branched_from"][
        "changes"] == ["agent: 'ce' -> 'ce-rmr'", "rmr: False -> True"]


def test_a_branch_takes_its_networks_from_another_run_at_the_same_iteration(tmp_path):
    # CE's replay and episodes under CE + RMR's networks (another seed, so they differ)
    ce, rmr, swap = (str(tmp_path / d) for d in ("ce", "ce-rmr", "swap"))
    assert Run(config("ce"), ce, 2).train(max_chunks=1) == 0
    assert Run(config("ce-rmr"), rmr, 2, seed=1).train(max_chunks=1) == 0
    run = Run.branch(ce, config("ce"), swap, networks_from=rmr)
    world, learners, s = state_leaves(ce), state_leaves(rmr), state_leaves(swap)
    assert s.keys() == world.keys()
    networks = [k for k in s if k[0].key in ("exploiter", "explorer", "predictor")]
    assert networks and not all(np.array_equal(world[k], learners[k]) for k in networks)
    assert all(np.array_equal(s[k], learners[k] if k in networks else world[k]) for k in s)
    assert json.loads(Path(swap, "config.json").read_text())["branched_from"]["changes"] \
        == [f"exploiter, explorer, predictor from {rmr}"]
    assert Path(swap, BEST).read_bytes() == Path(rmr, BEST).read_bytes()  # with the exploiter
    # some learners, and the exploiter's critic (its target and Adam state too): the
    # exploiter's actor and the best model stay CE's
    part = str(tmp_path / "part")
    Run.branch(ce, config("ce"), part, networks_from=rmr,
               networks=("explorer", "predictor", "exploiter.critic"))
    p = state_leaves(part)

    def swapped(k):
        return k[0].key in ("explorer", "predictor") or k[0].key == "exploiter" and \
            k[1].key in ("critic_params", "target_critic_params", "critic_opt_state")

    assert any(swapped(k) and k[0].key == "exploiter" for k in p)
    assert all(np.array_equal(p[k], learners[k] if swapped(k) else world[k]) for k in p)
    assert Path(part, BEST).read_bytes() == Path(ce, BEST).read_bytes()
    # a half's parts alone: the critic's target, the actor's weights (and the best model)
    parts = str(tmp_path / "parts")
    Run.branch(ce, config("ce"), parts, networks_from=rmr,
               networks=("exploiter.critic.target", "exploiter.actor.params"))
    p = state_leaves(parts)
    swapped_parts = [k for k in p if k[0].key == "exploiter"
                     and k[1].key in ("target_critic_params", "actor_params")]
    assert swapped_parts and not all(np.array_equal(world[k], learners[k])
                                     for k in swapped_parts)
    assert all(np.array_equal(p[k], learners[k] if k in swapped_parts else world[k])
               for k in p)
    assert Path(parts, BEST).read_bytes() == Path(rmr, BEST).read_bytes()
    for bad in (("critic",), ("exploiter", "exploiter.actor"),
                ("exploiter.critic", "exploiter.critic.opt"), ("exploiter.opt",)):
        with pytest.raises(RunError, match=f"networks {','.join(bad)}: must be distinct "
                                           "names of exploiter,explorer,predictor,"):
            Run.branch(ce, config("ce"), str(tmp_path / "bad"), networks_from=rmr,
                       networks=bad)
    with pytest.raises(RunError, match="networks 'exploiter': a tuple of names, not a "
                                       "string"):
        Run.branch(ce, config("ce"), str(tmp_path / "bad"), networks_from=rmr,
                   networks="exploiter")
    assert run.train(resume=True) == 0  # on to 80
    with pytest.raises(RunError, match="it is at iteration 40, the branch at 80"):
        Run.branch(swap, config("ce"), str(tmp_path / "late"), networks_from=rmr)
    one_seed = str(tmp_path / "one-seed")
    Run(config("ce"), one_seed, 1).write_config()  # its config alone: shapes come first
    with pytest.raises(RunError, match="differ in shape"):
        Run.branch(ce, config("ce"), str(tmp_path / "one"), networks_from=one_seed)
    no_explorer = str(tmp_path / "ddpg")
    Run(config("ddpg"), no_explorer, 2).write_config()
    for names, needle in ((("explorer",), "differ in shape"),
                          (("explorer.critic",), "explorer.critic: the branch or the run it "
                                                 "comes from has no explorer")):
        with pytest.raises(RunError, match=needle):
            Run.branch(ce, config("ce"), str(tmp_path / "x"), networks_from=no_explorer,
                       networks=names)


def test_a_rekeyed_branch_keeps_the_state_but_not_its_draws(tmp_path):
    source, keyed = str(tmp_path / "ce"), str(tmp_path / "keyed")
    assert Run(config("ce"), source, 2).train(max_chunks=1) == 0
    run = Run.branch(source, config("ce"), keyed, rekey=7)
    before, after = state_leaves(source), state_leaves(keyed)
    (key,) = [k for k in before if k[0].key == "key"]
    np.testing.assert_array_equal(after[key], jax.vmap(jax.random.fold_in, (0, None))(
        before[key], 7))
    assert all(np.array_equal(before[k], after[k]) for k in before if k != key)
    assert json.loads(Path(keyed, "config.json").read_text())["branched_from"]["changes"] \
        == ["training key folded with 7"]
    assert run.train(resume=True) == 0 and Run.open(source).train(resume=True) == 0
    obs = [k for k in before if k[0].key == "obs"]
    assert not np.array_equal(state_leaves(source)[obs[0]], state_leaves(keyed)[obs[0]])
    for bad in (-1, 2**32, True):
        with pytest.raises(InputError, match=rf"rekey = {bad!r}: must be an integer in "
                                             r"\[0, 4294967295\]"):
            Run.branch(source, config("ce"), str(tmp_path / "bad"), rekey=bad)


def test_the_fifo_prefix_stops_before_a_goals_memory_can_be_examined(tmp_path):
    c = config("ce-rmr", train_iters=1000)  # replay 2,000 at 8 episodes: 250 iterations
    assert fifo_prefix_limit(c, [-1, -1]) == math.inf
    assert fifo_prefix_limit(c, [70, 50]) == 50 + 250

    def chunk(run, iteration, first_goal):  # a chunk's checkpoint (a new file), the prefix
        atomic_write(os.path.join(run.run_dir, CHECKPOINT), str(iteration).encode())
        run._keep_fifo_prefix(iteration, np.array(first_goal))
        with open(os.path.join(run.run_dir, FIFO_PREFIX)) as f:
            return read_fifo_prefix(run.run_dir), int(f.read())

    run = Run(c, str(tmp_path), 2, keep_fifo_prefix=True)
    assert chunk(run, 40, [-1, -1]) == ({"iteration": 40, "final": False, "limit": None}, 40)
    assert chunk(run, 80, [50, -1]) == ({"iteration": 80, "final": False, "limit": 300}, 80)
    assert chunk(run, 280, [50, -1]) == ({"iteration": 280, "final": True, "limit": 300}, 280)  # 320 > 300
    assert chunk(run, 320, [50, 60]) == ({"iteration": 280, "final": True, "limit": 300}, 280)  # kept
    # a goal late in a chunk puts that chunk's end past the limit: the one before is final
    late = Run(c, str(tmp_path / "late"), 2, keep_fifo_prefix=True)
    os.makedirs(late.run_dir)
    assert chunk(late, 360, [-1, -1]) == ({"iteration": 360, "final": False, "limit": None}, 360)
    assert chunk(late, 400, [-1, 380 - 250]) == ({"iteration": 360, "final": True, "limit": 380},
                                                 360)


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
            Run(bad, str(tmp_path), 1, keep_fifo_prefix=True)
    rmr = str(tmp_path / "ce-rmr")
    Run(config("ce-rmr"), rmr, 1).write_config()
    with pytest.raises(RunError, match="has no fifo_prefix.msgpack"):
        Run.from_fifo_prefix(rmr, config("ce"), str(tmp_path / "ce"))
    with pytest.raises(RunError, match="without RMR, not .*lr_critic"):
        Run.from_fifo_prefix(rmr, config("ce", lr_critic=1e-2), str(tmp_path / "ce"))


def test_reproduce_shares_the_prefix_only_where_ce_differs_from_ce_rmr_in_rmr_alone():
    def configs(agents, **changes):
        return {a: make_config("quick", a, **changes) for a in agents}

    assert reproduce.share_fifo_prefix(configs(["ddpg", "ce", "ce-rmr", "ddpg-shaped"]))
    assert reproduce.share_fifo_prefix(configs(["ce", "ce-rmr"], learner="mp-dqn"))
    assert not reproduce.share_fifo_prefix(configs(["ddpg", "ce"]))
    assert not reproduce.share_fifo_prefix(configs(["ce", "ce-rmr"], rmr=False))
    assert not reproduce.share_fifo_prefix(configs(["ce", "ce-rmr"],
                                                   reward_kind=REWARD_HAND_CRAFTED))
    task = {"agent": "ce", "fifo_prefix_of": "nowhere"}
    assert not reproduce._fifo_prefix_ready(task, {"ce", "ce-rmr"})  # CE + RMR still to go
    assert reproduce._fifo_prefix_ready(task, {"ce"})  # CE + RMR ended
    assert reproduce._fifo_prefix_ready({"agent": "ddpg"}, {"ddpg", "ce-rmr"})


def test_a_branch_was_trained_where_its_source_was_up_to_the_branch():
    meta = {"branched_from": {"platforms": ["A", "B"]}, "platform": "B",
            "platform_changes": [{"iteration": 9, "platform": "C"}]}
    assert platforms(meta) == ["A", "B", "C"]
    assert platforms({"platform": None}) == [None]  # older than the record


def test_the_train_command_keeps_a_fifo_prefix_and_starts_ce_there(tmp_path, capsys):
    rmr, ce = str(tmp_path / "ce-rmr"), str(tmp_path / "ce")
    tiny = sets({**TINY, "train_iters": 40})
    assert cli.main(["train", "--agent", "ce-rmr", "--seeds", "2", "--keep-fifo-prefix",
                     "--out", rmr, *tiny]) == 0
    assert read_fifo_prefix(rmr)["final"]
    for extra, needle in ((["--set", "gamma=0.98"], "--set but train_iters"),
                          (["--agent", "ddpg"], "other --agent"),
                          (["--resume", rmr], "exclude each other"),
                          (["--keep-fifo-prefix"], "for a run from iteration 0")):
        assert cli.main(["train", "--from-fifo-prefix", rmr, "--out", ce, *extra]) == 2
        err = capsys.readouterr().err.strip()
        assert needle in err and len(err.splitlines()) == 1
    assert not os.path.exists(ce)
    assert cli.main(["train", "--from-fifo-prefix", rmr, "--out", ce]) == 0
    assert "started " + ce + " at iteration 40 of " in capsys.readouterr().out
    meta = json.loads(Path(ce, "config.json").read_text())
    assert (meta["config"]["agent"], meta["config"]["rmr"]) == ("ce", False)
    assert meta["branched_from"]["iteration"] == 40
    assert metrics_without_wall_time(ce) == metrics_without_wall_time(rmr)
    # another length: on past the prefix in one command, never short of it
    longer, short = str(tmp_path / "longer"), str(tmp_path / "short")
    assert cli.main(["train", "--from-fifo-prefix", rmr, "--out", short,
                     "--set", "train_iters=20"]) == 2
    assert "Config.train_iters = 20: " in capsys.readouterr().err and not os.path.exists(short)
    assert cli.main(["train", "--from-fifo-prefix", rmr, "--out", longer,
                     "--set", "train_iters=80"]) == 0
    meta = json.loads(Path(longer, "config.json").read_text())
    assert meta["config"]["train_iters"] == 80 and meta["branched_from"]["iteration"] == 40
    assert int(metrics_without_wall_time(longer)[-1].split(",")[2]) == 80
