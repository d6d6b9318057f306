"""experiments/branch.py: a branch starts from another run's checkpoint, with changes, other
networks or another key (RESULTS.md, "What RMR's replay holds and what it changes")."""

import json
import os
from pathlib import Path

import jax
import numpy as np
import pytest
from flax import serialization

from hfojax.learner.presets import make_config
from hfojax.errors import InputError, RunError
from hfojax.runs.config_record import platform
from hfojax.runs.files import BEST, CHECKPOINT
from hfojax.runs.run import Run
from experiments import branch
from tests.tiny_runs import TINY, metrics_without_wall_time

TINY_80 = {**TINY, "hidden": (16,), "predictor_hidden": (16,), "train_iters": 80}


def config(agent, **changes):
    return make_config("quick", agent, **{**TINY_80, **changes})


def state_leaves(run_dir):
    with open(os.path.join(run_dir, CHECKPOINT), "rb") as f:
        raw = serialization.msgpack_restore(f.read())
    return dict(jax.tree_util.tree_flatten_with_path(raw["state"])[0])


def test_branches_between_fifo_and_rmr_before_rmr_kept_a_memory_go_on_as_the_other(tmp_path):
    """Before RMR keeps a memory the two buffers are one computation: CE + RMR branched
    without RMR goes on as CE alone, CE branched into RMR as CE + RMR, RMR's counters
    counting from 0."""
    alone, rmr, ce = (str(tmp_path / d) for d in ("alone", "ce-rmr", "ce"))
    assert Run(config("ce"), alone, 2).train() == 0
    assert Run(config("ce-rmr"), rmr, 2).train(max_chunks=1) == 0
    assert Run(config("ce"), ce, 2).train(max_chunks=1) == 0
    to_fifo = branch.branch(rmr, config("ce"), str(tmp_path / "to-fifo"))
    to_rmr = branch.branch(ce, config("ce-rmr"), str(tmp_path / "to-rmr"))
    assert to_fifo.train(resume=True) == 0
    assert metrics_without_wall_time(to_fifo.run_dir) == metrics_without_wall_time(alone)
    assert json.loads(Path(to_fifo.run_dir, "config.json").read_text())["branched_from"][
        "changes"] == ["agent: 'ce-rmr' -> 'ce'", "rmr: True -> False"]
    assert Run.open(rmr).train(resume=True) == 0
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
    run = branch.branch(ce, config("ce"), swap, networks_from=rmr)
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
    branch.branch(ce, config("ce"), part, networks_from=rmr,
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
    branch.branch(ce, config("ce"), parts, networks_from=rmr,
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
            branch.branch(ce, config("ce"), str(tmp_path / "bad"), networks_from=rmr,
                       networks=bad)
    with pytest.raises(RunError, match="networks 'exploiter': a tuple of names, not a "
                                       "string"):
        branch.branch(ce, config("ce"), str(tmp_path / "bad"), networks_from=rmr,
                   networks="exploiter")
    assert run.train(resume=True) == 0  # on to 80
    with pytest.raises(RunError, match="it is at iteration 40, the branch at 80"):
        branch.branch(swap, config("ce"), str(tmp_path / "late"), networks_from=rmr)
    one_seed = str(tmp_path / "one-seed")
    Run(config("ce"), one_seed, 1).write_config()  # its config alone: shapes come first
    with pytest.raises(RunError, match="differ in shape"):
        branch.branch(ce, config("ce"), str(tmp_path / "one"), networks_from=one_seed)
    no_explorer = str(tmp_path / "ddpg")
    Run(config("ddpg"), no_explorer, 2).write_config()
    for names, needle in ((("explorer",), "differ in shape"),
                          (("explorer.critic",), "explorer.critic: the branch or the run it "
                                                 "comes from has no explorer")):
        with pytest.raises(RunError, match=needle):
            branch.branch(ce, config("ce"), str(tmp_path / "x"), networks_from=no_explorer,
                       networks=names)


def test_a_rekeyed_branch_keeps_the_state_but_not_its_draws(tmp_path):
    source, keyed = str(tmp_path / "ce"), str(tmp_path / "keyed")
    assert Run(config("ce"), source, 2).train(max_chunks=1) == 0
    run = branch.branch(source, config("ce"), keyed, rekey=7)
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
            branch.branch(source, config("ce"), str(tmp_path / "bad"), rekey=bad)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("branch") / "run")
    assert Run(make_config("quick", "ce-rmr", **TINY), out, 2).train() == 0
    return out


@pytest.mark.slow  # 3 tiny trainings; the test above covers the mechanism
def test_the_script_continues_a_run_with_changed_learner_settings(trained, tmp_path):
    # A branch without changes continues to the source's numbers: `trained`'s first
    # 80 iterations equal 40 + a branch trained on to 80.
    short = str(tmp_path / "short")
    assert Run(make_config("quick", "ce-rmr", **{**TINY, "train_iters": 40}), short,
                       2).train() == 0
    same = str(tmp_path / "same")
    assert branch.main([short, "--out", same, "--set", "train_iters=80"]) == 0
    assert metrics_without_wall_time(same) == metrics_without_wall_time(trained)[:1 + 2 * 2]
    changed = str(tmp_path / "changed")
    assert branch.main([short, "--out", changed, "--set", "train_iters=80",
                        "--set", "advantage_alpha=0.5"]) == 0
    rows = metrics_without_wall_time(changed)
    assert rows[:3] == metrics_without_wall_time(short) and rows[3:] != \
        metrics_without_wall_time(same)[3:]
    meta = json.loads(Path(changed, "config.json").read_text())
    assert meta["config"]["advantage_alpha"] == 0.5 and meta["seeds"] == 2
    assert meta["branched_from"] == {"run": short, "iteration": 40, "changes": [
        "advantage_alpha: 0.0 -> 0.5", "train_iters: 40 -> 80"], "platforms": [platform()]}


@pytest.mark.parametrize("extra, needle", [
    (["--set", "hidden=[32]"], "changes the training state's shapes"),
    (["--set", "train_iters=40"], "cannot be shorter"),
    (["--set", "train_iters=40", "--networks-from", "y"], "cannot be shorter"),  # before y
    (["--agent", "ddpg"], "curiosity: True -> False; rmr: True -> False"),
    (["--networks-from", "y", "--networks", "critic"], "networks critic: must be distinct"),
    (["--networks-from", "y", "--networks", "exploiter.critic,exploiter.critic.opt"],
     "none with a part of itself"),
    (["--networks", "explorer"], "--networks goes with --networks-from"),
    (["--rekey", "-1"], "rekey = -1: must be an integer in [0, 4294967295]"),
])
def test_the_scripts_refusals_are_one_line(trained, tmp_path, capsys, extra, needle):
    out = str(tmp_path / "b")
    assert branch.main([trained, "--out", out, *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1
    assert not os.path.exists(os.path.join(out, "config.json"))


def test_a_branch_into_a_run_directory_is_refused(trained, capsys):
    assert branch.main([trained, "--out", trained]) == 2
    assert "already holds a run" in capsys.readouterr().err


def test_train_has_no_branching_flags(capsys):
    from hfojax import cli

    with pytest.raises(SystemExit):
        cli.main(["train", "--help"])
    text = capsys.readouterr().out
    for flag in ("--branch", "--networks", "--rekey", "--keep-fifo-prefix", "--from-fifo-prefix"):
        assert flag not in text
