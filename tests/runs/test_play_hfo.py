"""`hfojax play-hfo` end to end on a stand-in for HFO's Python API (`tests.hfo_standin`),
whose episodes are hfojax's own; and, with `-m hfo` and HFOJAX_HFO_DIR naming a built
HFO tree, against the real server."""

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import time

import jax
import numpy as np
import pytest

from hfojax import cli
from hfojax.env import referee
from hfojax.env.environment import HFOEnv
from hfojax.env.wrappers import hfo_server
from hfojax.errors import InputError, RunError
from hfojax.learner.evaluation import greedy_policy
from hfojax.learner.train import env_params
from hfojax.runs import play_hfo
from hfojax.runs.run import Run
from tests import hfo_standin
from tests.ports import free_port
from tests.tiny_runs import TINY, sets


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("run") / "shaped")
    assert cli.main(["train", "--agent", "ddpg-shaped", "--preset", "quick", "--seeds", "2",
                     "--out", out, *sets(TINY)]) == 0
    return out


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    return hfo_standin.make_tree(tmp_path_factory.mktemp("hfo") / "HFO")


@pytest.fixture
def server(trained, monkeypatch):
    """The stand-in server, its episodes under the run's rules."""
    monkeypatch.setattr(hfo_standin, "PARAMS", env_params(Run.open(trained).config))
    monkeypatch.setattr(hfo_standin, "connections", [])
    with hfo_standin.Server() as running:
        yield running


def play(*argv) -> int:
    parser = argparse.ArgumentParser()
    play_hfo.add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["play-hfo", *argv])
    return args.func(args)


def read_result(run_dir):
    with open(os.path.join(run_dir, play_hfo.EVALUATION_HFO)) as f:
        return json.load(f)


def own_counts(run_dir, model, seeds, episodes):
    """Each seed's outcomes [5] in hfojax's own environment from the stand-in's draws (one
    key chain from PRNGKey(0) over the seeds played), stepped with the policy's flat
    actions as the learner's evaluation steps them, unclipped."""
    run = Run.open(run_dir)
    actors, _, _ = run.exploiters(model)
    env, params = HFOEnv(run.config.n_kinds), env_params(run.config)
    policy = jax.jit(greedy_policy(run.config))
    step, reset = jax.jit(env.step), jax.jit(env.reset)
    key, k = jax.random.split(jax.random.PRNGKey(0))
    obs, state = reset(k, params)
    counts = []
    for s in seeds:
        actor = jax.tree.map(lambda x, s=s: x[s], actors)
        outcomes = np.zeros(5, int)
        while outcomes.sum() < episodes:
            key, k = jax.random.split(key)
            obs, state, _, _, _, info = step(k, state, policy(actor, None, obs), params)
            outcomes[int(info["outcome"])] += int(info["outcome"]) != referee.IN_GAME
        counts.append(outcomes)
    return counts


def test_play_hfo_writes_its_evaluation(trained, tree, server, capsys):
    assert play(trained, "--hfo", tree, "--port", str(server.port), "--episodes", "3",
                "--model", "best", "--server-command", "bin/HFO --offense-agents 1") == 0
    out = capsys.readouterr().out.splitlines()
    result = read_result(trained)
    run = Run.open(trained)
    _, iteration, extra = run.exploiters("best")
    assert result["model"] == "best" and result["iteration"] == iteration
    assert result["episodes"] == 3 and result["seeds"] == [0, 1]
    assert result["selected_iteration"] == extra["selected_iteration"]
    assert result["selection_episodes"] == extra["selection_episodes"]
    assert result["episode_rules"] == {"frames_per_trial": TINY["frames_per_trial"],
                                       "untouched_time": TINY["untouched_time"]}
    assert result["server"] == {"host": "localhost", "port": server.port,
                                "hfo_dir": os.path.abspath(tree), "hfo_commit": None,
                                "command": "bin/HFO --offense-agents 1",
                                "feature_set": "LOW_LEVEL_FEATURE_SET"}
    assert result["invalid_actions"] == [0, 0]
    for s, counts in enumerate(own_counts(trained, "best", [0, 1], 3)):
        goals = counts[referee.GOAL]
        assert result["success_rate"][s] == goals / 3
        assert result["shares"][s] == {"GOAL": goals / 3, "OUT_OF_BOUNDS": counts[3] / 3,
                                       "OUT_OF_TIME": counts[4] / 3}
        assert out[s].startswith(f"seed {s}: success rate {goals / 3:.3f}")
    (connection,) = hfo_standin.connections
    assert connection.episodes == 6 and not connection.alive  # all on one connection; QUIT
    assert connection.commands[-1] == (hfo_standin.QUIT, ())
    kinds = {kind for kind, _ in connection.commands[:-1]}
    assert kinds <= {hfo_standin.DASH, hfo_standin.TURN, hfo_standin.KICK}  # 3 kinds


def test_play_hfo_plays_the_seeds_asked(trained, tree, server):
    assert play(trained, "--hfo", tree, "--port", str(server.port), "--episodes", "2",
                "--seeds", "1") == 0
    result = read_result(trained)
    assert result["model"] == "last" and result["seeds"] == [1]
    assert len(result["success_rate"]) == len(result["first_goal_iteration"]) == 1
    assert result["first_goal_iteration"] == Run.open(trained).exploiters("last")[2][
        "first_goal_iteration"][1:]
    assert result["server"]["command"] is None
    assert hfo_standin.connections[0].episodes == 2


def test_the_server_command_may_come_from_the_environment(trained, tree, server, monkeypatch):
    monkeypatch.setenv(play_hfo.SERVER_COMMAND_ENV, "HFO --fullstate")
    assert play(trained, "--hfo", tree, "--port", str(server.port), "--episodes", "1",
                "--seeds", "0") == 0
    assert read_result(trained)["server"]["command"] == "HFO --fullstate"


@pytest.mark.parametrize("change,match", [
    (lambda tmp: {"--hfo": [f"{tmp}/nowhere"]}, "--hfo .*: no such directory"),
    (lambda tmp: {"--hfo": [str(tmp)]}, "--hfo .*: no hfo module there"),
    (lambda tmp: {"--port": [str(free_port(socket.SOCK_DGRAM))]}, "--port [0-9]+: no soccer server answers"),
    (lambda tmp: {"--seeds": ["2"]}, "--seeds = 2: must be an integer in \\[0, 1\\]"),
    (lambda tmp: {"--seeds": ["0", "0"]}, "--seeds \\[0, 0\\]: a seed is named twice"),
    (lambda tmp: {"--episodes": ["0"]}, "--episodes = 0: must be an integer in"),
])
def test_play_hfo_refuses_in_one_line(change, match, trained, tree, server, tmp_path):
    flags = {"--hfo": [tree], "--port": [str(server.port)], "--episodes": ["1"],
             **change(tmp_path)}
    with pytest.raises(InputError, match=match) as exc:
        play(trained, *[x for flag, values in flags.items() for x in (flag, *values)])
    assert "\n" not in str(exc.value) and hfo_standin.connections == []


def test_a_run_without_a_best_model_is_refused(trained, tree, server, tmp_path):
    copy = str(tmp_path / "copy")
    shutil.copytree(trained, copy, ignore=shutil.ignore_patterns("evaluation*", "best*"))
    with pytest.raises(RunError, match="no best model") as exc:
        play(copy, "--hfo", tree, "--port", str(server.port), "--model", "best")
    assert "\n" not in str(exc.value) and hfo_standin.connections == []
    with pytest.raises(RunError, match="no run directory"):
        play(str(tmp_path / "none"), "--hfo", tree, "--port", str(server.port))


def test_a_server_that_goes_down_is_reported(trained, tree, server, tmp_path, monkeypatch):
    copy = str(tmp_path / "copy")
    shutil.copytree(trained, copy, ignore=shutil.ignore_patterns("evaluation*"))
    monkeypatch.setattr(hfo_standin, "TRIALS", 3)
    with pytest.raises(ConnectionError, match="ended after 1 of 2 episodes .ServerDown.*--trials"):
        play(copy, "--hfo", tree, "--port", str(server.port), "--episodes", "2")
    assert not os.path.exists(os.path.join(copy, play_hfo.EVALUATION_HFO))


def test_the_stand_in_refuses_what_hfo_warns_of():
    """The stand-in checks the ranges that `server_command` clips to."""
    env = hfo_standin.HFOEnvironment()
    with pytest.raises(AssertionError, match="outside"):
        env.act(hfo_standin.KICK, -5.0, 0.0)
    with pytest.raises(AssertionError, match="takes 1 params"):
        env.act(hfo_standin.TURN, 5.0, 0.0)


# --- against the real HFO -------------------------------------------------------

HFO_DIR = os.environ.get("HFOJAX_HFO_DIR")


@pytest.mark.hfo
@pytest.mark.skipif(not HFO_DIR, reason="HFOJAX_HFO_DIR names no built HFO tree")
def test_play_hfo_on_the_real_server(trained):
    """HFO started headless with --fullstate under the run's rules; 5 episodes a seed."""
    port = free_port(socket.SOCK_DGRAM)
    command = [os.path.join(HFO_DIR, "bin", "HFO"), "--offense-agents", "1", "--fullstate",
               "--headless", "--no-logging", "--port", str(port), "--frames-per-trial",
               str(TINY["frames_per_trial"]), "--untouched-time", str(TINY["untouched_time"])]
    server = subprocess.Popen(command, cwd=HFO_DIR, start_new_session=True,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                hfo_server.require_server("localhost", port)
                break
            except InputError:
                assert server.poll() is None and time.monotonic() < deadline, "HFO did not start"
                time.sleep(0.5)
        assert play(trained, "--hfo", HFO_DIR, "--port", str(port), "--episodes", "5",
                    "--model", "best", "--server-command", " ".join(command)) == 0
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(30)
    result = read_result(trained)
    assert result["episodes"] == 5 and result["invalid_actions"] == [0, 0]
    for shares in result["shares"]:
        assert sum(shares.values()) == pytest.approx(1.0)
