"""`hfojax play-hfo`: a run's exploiters, played greedily on the real HFO server.

    HFO_DIR/bin/HFO --offense-agents 1 --fullstate --headless --port 6000 &
    hfojax play-hfo runs/ddpg-shaped --hfo HFO_DIR --port 6000 --episodes 200 --model best

One connection, as the server's offense agent with low-level features
(`hfojax.env.wrappers.hfo_server`), plays each chosen seed's exploiter (the
learner's `greedy_policy`), N episodes a seed, one seed after another. The result,
evaluation_hfo.json, sits beside the run's evaluation.json / evaluation_best.json in
their format (per seed: success rate, steps to goal, outcome shares; the episodes),
with the model and its iteration, the seeds played, the run's episode rules (which
HFO's --frames-per-trial and --untouched-time should repeat), and the server: host,
port, HFO_DIR, its git commit where HFO_DIR is a git checkout, and the command that
started it, which HFO's API does not tell: --server-command, else the environment's
HFOJAX_HFO_SERVER_COMMAND, else null.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp

from hfojax.env import actions
from hfojax.env.wrappers import hfo_server
from hfojax.errors import INT32_MAX, InputError, require_int
from hfojax.learner.evaluation import greedy_policy, result_of
from hfojax.runs.evaluation import per_seed_lists
from hfojax.runs.files import atomic_write
from hfojax.runs.run import Run

EVALUATION_HFO = "evaluation_hfo.json"
SERVER_COMMAND_ENV = "HFOJAX_HFO_SERVER_COMMAND"


def add_parser(subparsers) -> None:
    """The `play-hfo` subcommand."""
    p = subparsers.add_parser("play-hfo", help="a run's exploiters on the real HFO server")
    p.add_argument("run_dir")
    p.add_argument("--hfo", required=True, metavar="HFO_DIR",
                   help="the root of a built HFO tree (LARG/HFO: hfo/hfo.py, bin/HFO)")
    p.add_argument("--model", choices=["last", "best"], default="last",
                   help="the last exploiter (the checkpoint's) or the best that selection "
                        "kept (Config.select_episodes > 0)")
    p.add_argument("--seeds", type=int, nargs="+", metavar="S",
                   help="the run's seeds to play, by index (default: all)")
    p.add_argument("--port", type=int, default=6000, help="HFO's --port (default 6000)")
    p.add_argument("--host", default="localhost")
    p.add_argument("--episodes", type=int, default=200, help="episodes per seed (default 200)")
    p.add_argument("--server-command", metavar="TEXT",
                   help=f"the command that started HFO, recorded as given (default: "
                        f"${SERVER_COMMAND_ENV})")
    p.set_defaults(func=cmd_play_hfo)


def cmd_play_hfo(args) -> int:
    result = play_run(args.run_dir, args.hfo, args.port, args.episodes, model=args.model,
                      seeds=args.seeds, host=args.host, server_command=args.server_command)
    for s, rate, steps in zip(result["seeds"], result["success_rate"], result["steps_to_goal"]):
        print(f"seed {s}: success rate {rate:.3f}  steps to goal {steps:.1f}  (HFO)")
    return 0


def play_run(run_dir: str, hfo_dir: str, port: int, episodes: int, model: str = "last",
             seeds: list[int] | None = None, host: str = "localhost",
             server_command: str | None = None) -> dict:
    """Each chosen seed's exploiter, `episodes` episodes on the HFO server at host:port;
    writes and returns evaluation_hfo.json's content."""
    episodes = require_int("--episodes", episodes, 1, INT32_MAX)
    api = hfo_server.load_api(hfo_dir)
    run = Run.open(run_dir)
    seeds = require_seeds(seeds, run.seeds)
    actors, iteration, extra = run.exploiters(model)
    config = run.config
    act = greedy_actor(config)
    rules = {"frames_per_trial": config.frames_per_trial, "untouched_time": config.untouched_time}
    env = hfo_server.connect(api, hfo_dir, port, host)
    per_seed = []
    try:
        for s in seeds:
            print(f"hfojax: seed {s}: {episodes} episodes on HFO at {host}:{port}",
                  file=sys.stderr)
            params = jax.tree.map(lambda x, s=s: x[s], actors)
            counts = hfo_server.play(
                env, api, lambda obs, params=params: act(params, jnp.asarray(obs)), episodes)
            per_seed.append({**result_of(counts), "invalid_actions": int(counts["invalid_actions"])})
    finally:
        hfo_server.quit_server(env, api)
    result = {"model": model, "iteration": iteration, "episodes": episodes, "seeds": seeds,
              **per_seed_lists(per_seed),
              "invalid_actions": [r["invalid_actions"] for r in per_seed],
              **{k: [v[s] for s in seeds] if isinstance(v, list) else v
                 for k, v in extra.items()},
              "episode_rules": rules,
              "server": {"host": host, "port": port, "hfo_dir": os.path.abspath(hfo_dir),
                         "hfo_commit": git_commit(hfo_dir),
                         "command": server_command or os.environ.get(SERVER_COMMAND_ENV),
                         "feature_set": "LOW_LEVEL_FEATURE_SET"}}
    atomic_write(os.path.join(run_dir, EVALUATION_HFO), json.dumps(result, indent=1).encode())
    return result


def require_seeds(seeds: list[int] | None, n_seeds: int) -> list[int]:
    """The seed indices to play (all if None): each in [0, n_seeds - 1], none twice."""
    if seeds is None:
        return list(range(n_seeds))
    for s in seeds:
        require_int("--seeds", s, 0, n_seeds - 1)
    if len(set(seeds)) != len(seeds):
        raise InputError(f"--seeds {seeds}: a seed is named twice")
    return [int(s) for s in seeds]


def greedy_actor(config):
    """`act(actor_params, obs [59]) -> Action`, jitted: the exploiter's greedy action."""
    policy = greedy_policy(config)
    return jax.jit(lambda params, obs: actions.from_flat(policy(params, None, obs),
                                                         config.n_kinds))


def git_commit(path: str) -> str | None:
    """The commit checked out at `path` if `path` is the top of a git checkout, else None."""
    try:
        out = subprocess.run(["git", "-C", path, "rev-parse", "--show-toplevel", "HEAD"],
                             capture_output=True, text=True, timeout=30, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    lines = out.stdout.split()
    if len(lines) != 2 or os.path.realpath(lines[0]) != os.path.realpath(path):
        return None
    return lines[1]
