"""Published gym-soccer clients on hfojax with only Gymnasium's own changes and the id (by hand, not pytest).

    python experiments/gym_soccer_clients.py                     # our own loop, in the clients' style
    python experiments/gym_soccer_clients.py --mp-dqn ~/MP-DQN --episodes 5 --evaluation-episodes 2
    python experiments/gym_soccer_clients.py --mp-dqn ~/MP-DQN --scripts run_soccer_pdqn.py

Without `--mp-dqn` it runs, on each id, a loop written the way MP-DQN's soccer scripts are
(cycraig/MP-DQN at eec13eb, run_soccer_pdqn.py): a flat 7-number `pad_action`, `done =
terminated or truncated`, `info['status']`, and prints each id's returns and statuses.

With `--mp-dqn PATH` (a user's checkout of cycraig/MP-DQN, with torch and click installed;
`--site DIR` adds a package folder to the clients' path) it copies the checkout to a temporary
folder, changes there only the lines `EDITS` lists, each printed (the Gymnasium API: `import
gymnasium as gym`, reset's `(obs, info)`, step's five values, Gymnasium's episode statistics
in place of gym's removed `Monitor`; the id: `hfojax/SoccerScoreGoal-v0`; and NumPy 2's two
lines, the TURN's entry in `pad_action` and the scaling wrapper), and runs each script for a
few episodes. A line of `EDITS` missing from the checkout is reported, and that script is not
run. Nothing of the client is kept here.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
IDS = ("hfojax/Soccer-v0", "hfojax/SoccerEmptyGoal-v0", "hfojax/SoccerScoreGoal-v0")

FIVE = "terminated, truncated, {} = {}; terminal = terminated or truncated"
IMPORT = ("import gym", "import gymnasium as gym")
GYMNASIUM = [IMPORT, ("from gym.spaces import Tuple, Box", "from gymnasium.spaces import Tuple, Box")]
SCRIPT = [IMPORT,
    ("import gym_soccer", "import hfojax  # registers hfojax/SoccerScoreGoal-v0"),
    ("from gym.wrappers import Monitor", "from gymnasium.wrappers import RecordEpisodeStatistics"),
    ("env = gym.make('SoccerScoreGoal-v0')", "env = gym.make('hfojax/SoccerScoreGoal-v0')"),
    ("env = Monitor(env, directory=os.path.join(dir, str(seed)), video_callable=False, "
     "write_upon_reset=False, force=True)",
     "env = RecordEpisodeStatistics(env, buffer_length=episodes); "
     "os.makedirs(os.path.join(dir, str(seed)), exist_ok=True)"),
    ("returns = env.get_episode_rewards()", "returns = list(env.return_queue)")]
# NumPy 2's change, not Gymnasium's: a 1-element array no longer fills one entry (the TURN's)
NUMPY2 = [("action[3] = act_param", "action[[3]] = act_param")]
SCALED_TURN = [("action[3] = self.range[1] * (action[3] + 1) / 2. + self.low[1]",
                "action[[3]] = self.range[1] * (action[3] + 1) / 2. + self.low[1]")]
# (line as cycraig/MP-DQN at eec13eb has it, the line for Gymnasium), by file; indentation kept
EDITS = {
    "run_soccer_pdqn.py": SCRIPT + NUMPY2 + [
        ("state = env.reset()", "state, _ = env.reset()"),
        ("state, reward, terminal, info = env.step(action)",
         "state, reward, " + FIVE.format("info", "env.step(action)")),
        ("next_state, reward, terminal, info = env.step(action)",
         "next_state, reward, " + FIVE.format("info", "env.step(action)"))],
    "run_soccer_paddpg.py": SCRIPT + NUMPY2 + [
        ("state = env.reset()", "state, _ = env.reset()"),
        ("state, reward, terminal, info = env.step(action)",
         "state, reward, " + FIVE.format("info", "env.step(action)")),
        ("next_state, reward, terminal, info = ret", "next_state, reward, " + FIVE.format("info", "ret"))],
    "run_soccer_qpamdp.py": SCRIPT + [
        ("state, _ = env.reset()", "(state, _), _ = env.reset()"),
        ("(s, _), reward, terminal, info = env.step(action)",
         "(s, _), reward, " + FIVE.format("info", "env.step(action)"))],
    "agents/qpamdp.py": [
        ("state, _ = env.reset()", "(state, _), _ = env.reset()"),
        ("(new_state, time_steps), reward, terminal, _ = env.step(self._pad_action(act, param))",
         "(new_state, time_steps), reward, " + FIVE.format("_", "env.step(self._pad_action(act, param))")),
        ("returns = np.array(env.get_episode_rewards())", "returns = np.array(env.return_queue)")],
    "common/soccer_domain.py": GYMNASIUM + SCALED_TURN,
    "common/wrappers.py": GYMNASIUM + [
        ("state = self.env.reset(**kwargs)", "state, info = self.env.reset(**kwargs)"),
        ("return state, 0", "return (state, 0), info"),
        ("state, reward, terminal, info = self.env.step(action)",
         "state, reward, terminated, truncated, info = self.env.step(action)"),
        ("return obs, reward, terminal, info", "return obs, reward, terminated, truncated, info")],
}
SUMMARY = re.compile(r" R:|^Ave\.|time:")  # the lines MP-DQN's scripts print as they go
# the files each script runs, beyond itself
NEEDS = {"run_soccer_pdqn.py": ["common/soccer_domain.py"],
         "run_soccer_paddpg.py": ["common/soccer_domain.py"],
         "run_soccer_qpamdp.py": ["common/soccer_domain.py", "common/wrappers.py", "agents/qpamdp.py"]}


def pad_action(act, act_param):
    """A flat gym-soccer action as MP-DQN's `pad_action` builds it: 7 numbers, by index."""
    action = np.zeros((7,))
    action[0] = act
    action[{0: [1, 2], 1: [3], 2: [4, 5]}[act]] = act_param
    return action


def own_loop(episodes: int, seed: int) -> None:
    """Uniformly random gym-soccer actions on each id, MP-DQN's loop with Gymnasium's API."""
    import gymnasium

    import hfojax  # noqa: F401  (registers the ids)

    rng = np.random.default_rng(seed)
    for env_id in IDS:
        env = gymnasium.make(env_id)
        returns, statuses = [], []
        for episode in range(episodes):
            state, _ = env.reset(seed=seed + episode)
            info, terminal, total = {'status': "NOT_SET"}, False, 0.0
            while not terminal:
                state = np.array(state, dtype=np.float32, copy=False)
                act = int(rng.integers(3))
                param = ([rng.uniform(0, 100), rng.uniform(-180, 180)] if act != 1
                         else rng.uniform(-180, 180))
                state, reward, terminated, truncated, info = env.step(pad_action(act, param))
                terminal = terminated or truncated
                total += reward
            returns.append(total)
            statuses.append(info['status'])
        print(f"{env_id}: {episodes} episodes, mean return {np.mean(returns):.3f}, "
              f"statuses {sorted(set(statuses))}")


def edit(folder: str, path: str) -> list[str]:
    """Apply `EDITS[path]` to folder/path; the lines changed, or the edits that found no line."""
    full = os.path.join(folder, path)
    with open(full) as f:
        lines = f.read().split("\n")
    done, missing = [], []
    for old, new in EDITS[path]:
        hits = [i for i, line in enumerate(lines) if line.strip() == old]
        if not hits:
            missing.append(f"{path}: no line {old!r}")
        for i in hits:
            indent = lines[i][:len(lines[i]) - len(lines[i].lstrip())]
            lines[i] = indent + new
            done.append(f"{path}:{i + 1}: {old}  ->  {new}")
    with open(full, "w") as f:
        f.write("\n".join(lines))
    if missing:
        raise LookupError("; ".join(missing))
    return done


def run_client(checkout: str, scripts: list[str], args) -> int:
    failures, edited = 0, set()
    with tempfile.TemporaryDirectory() as folder:
        work = os.path.join(folder, "client")
        shutil.copytree(checkout, work, ignore=shutil.ignore_patterns(".git", "results"))
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(
            [p for p in (args.site, ROOT, os.environ.get("PYTHONPATH")) if p])}
        for script in scripts:
            try:
                paths = [p for p in [script] + NEEDS[script] if p not in edited]
                changes = [line for path in paths for line in edit(work, path)]
                edited.update(paths)
            except LookupError as err:
                print(f"{script}: not run, the checkout differs from eec13eb: {err}")
                failures += 1
                continue
            print(f"== {script}: {len(changes)} lines changed")
            print("\n".join(f"   {line}" for line in changes))
            command = [sys.executable, script, "--episodes", str(args.episodes),
                       "--evaluation-episodes", str(args.evaluation_episodes), "--seed", str(args.seed)]
            try:
                done = subprocess.run(command, cwd=work, env=env, capture_output=True, text=True,
                                      timeout=args.timeout)
            except subprocess.TimeoutExpired:
                print(f"   timed out after {args.timeout} s")
                failures += 1
                continue
            if done.returncode == 0:  # the scripts' progress and evaluation lines
                tail = [line for line in done.stdout.split("\n") if SUMMARY.search(line)]
            else:
                tail = done.stderr.strip().split("\n")[-args.tail:]
            print(f"   exit status {done.returncode}; "
                  f"{'its summary' if done.returncode == 0 else 'the last lines of its errors'}:")
            print("\n".join(f"   | {line}" for line in tail))
            failures += done.returncode != 0
    return failures


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--mp-dqn", default=None, help="a checkout of cycraig/MP-DQN")
    parser.add_argument("--scripts", nargs="+", default=list(NEEDS), choices=list(NEEDS))
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--evaluation-episodes", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--site", default=None, help="a package folder for the clients (torch, click)")
    parser.add_argument("--timeout", type=int, default=900, help="seconds per script")
    parser.add_argument("--tail", type=int, default=12, help="lines of a failed script's errors shown")
    args = parser.parse_args(argv)
    if args.mp_dqn is None:
        own_loop(args.episodes, args.seed)
        return 0
    return run_client(os.path.abspath(args.mp_dqn), args.scripts, args)


if __name__ == "__main__":
    sys.exit(main())
