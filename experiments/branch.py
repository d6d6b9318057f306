"""Branch a run: a new run directory from another's last checkpoint, with changes.

    python experiments/branch.py runs/ce-rmr --out runs/al --set advantage_alpha=0.9
    python experiments/branch.py runs/ce-rmr --out runs/fifo --agent ce
    python experiments/branch.py runs/ce --out runs/swap --networks-from runs/ce-rmr \\
        --networks exploiter.critic
    python experiments/branch.py runs/ce --out runs/draw2 --rekey 2

The branch starts from SOURCE's state, best model and metrics rows and trains
on to its `train_iters` (`--set train_iters=N`). Its config is SOURCE's with
`--set` / `--config` changes that keep the training state's shapes (a learner
setting, not a network size); without changes it goes on to SOURCE's own
numbers. `--agent ce` branches a CE + RMR run into FIFO replay of what its
buffer holds (`replay.as_fifo`), `--agent ce-rmr` a CE run into RMR replay
(`replay.as_rmr`). `--networks-from RUN` takes the learners named in
`--networks` (the exploiter, explorer or predictor, a DDPG learner's half, or
a half's weights, target or Adam state: `SWAPPABLE`) from RUN at the same
iteration, over SOURCE's replay, episodes under way, epsilon and key; the best
model comes with the exploiter's actor's weights. `--rekey N` folds N into
every seed's training key: the same state, other draws from there on (what
chance alone makes of a difference). These were the tools of RESULTS.md's
"What RMR's replay holds and what it changes".
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

import jax

from hfojax.cli import overrides_from, parse_override
from hfojax.learner.presets import AGENTS, for_agent, make_config
from hfojax.errors import REFUSALS, RunError, require_int
from hfojax.runs.config_record import config_diff, read_config
from hfojax.runs.files import BEST, require_no_run
from hfojax.runs.run import Run, replay_read_as

NETWORKS = ("exploiter", "explorer", "predictor")  # train.TrainingState's learners
# a DDPG learner's half's parts, as ddpg.AgentState's fields: its weights, target, Adam state
PARTS = {"params": "{}_params", "target": "target_{}_params", "opt": "{}_opt_state"}
# the learners, the DDPG learners' halves (each with all its parts) and the parts alone
SWAPPABLE = NETWORKS + tuple(f"{learner}.{half}{part}" for learner in ("exploiter", "explorer")
                             for half in ("actor", "critic")
                             for part in ("", *(f".{p}" for p in PARTS)))
BEST_MODEL_PART = "exploiter.actor.params"  # the part the best model holds


def holds(name: str, part: str) -> bool:
    """Whether swapping `name` (SWAPPABLE) swaps `part`: itself, or a part of it."""
    return part == name or part.startswith(name + ".")


def layout(shapes):
    """A pytree of ShapeDtypeStructs as (structure, [(shape, dtype)]), comparable."""
    leaves, treedef = jax.tree.flatten(shapes)
    return treedef, [(leaf.shape, leaf.dtype) for leaf in leaves]


def swapped(state, donor, names):
    """Training `state` with `donor`'s learners `names` (SWAPPABLE): a whole one
    ("exploiter"), a DDPG learner's half ("exploiter.critic": its weights, target and Adam
    state, ddpg.AgentState) or one of those parts ("exploiter.critic.target")."""
    for name in names:
        learner, _, rest = name.partition(".")
        half, _, part = rest.partition(".")
        theirs = getattr(donor, learner)
        if half:
            mine = getattr(state, learner)
            if mine is None or theirs is None:
                raise RunError(f"networks {name}: the branch or the run it comes from has no "
                               f"{learner}")
            fields = [PARTS[p].format(half) for p in ((part,) if part else PARTS)]
            theirs = mine.replace(**{f: getattr(theirs, f) for f in fields})
        state = state.replace(**{learner: theirs})
    return state


def swap_into(donor: Run, state, iteration: int, run: Run, names):
    """`run`'s training `state` with `donor`'s learners, halves or parts `names` at its
    last checkpoint; RunError unless that checkpoint is at `iteration` and they have
    `run`'s seeds and shapes."""
    shapes = run.state_shapes()
    if layout(jax.eval_shape(lambda s, d: swapped(s, d, names), shapes,
                             donor.state_shapes())) != layout(shapes):
        raise RunError(f"networks from {donor.run_dir}: its seeds or networks differ in "
                       f"shape from the branch's")
    theirs, it, _ = donor.load()
    if it != iteration:
        raise RunError(f"networks from {donor.run_dir}: it is at iteration {it}, the "
                       f"branch at {iteration}")
    return swapped(state, theirs, names)


def branch(source_dir: str, config, run_dir: str, devices=1, networks_from: str | None = None,
           networks: tuple[str, ...] = NETWORKS, rekey: int | None = None) -> Run:
    """The branch's Run (module docstring); train it with `train(resume=True)`."""
    if rekey is not None:
        rekey = require_int("rekey", rekey, 0, 2**32 - 1)  # fold_in's data is uint32
    if isinstance(networks, str):
        raise RunError(f"networks {networks!r}: a tuple of names, not a string")
    if not networks or len(set(networks)) != len(networks) or \
            not set(networks) <= set(SWAPPABLE) or \
            any(holds(n, m) for n in networks for m in networks if m != n):
        raise RunError(f"networks {','.join(networks) or '(none)'}: must be distinct "
                       f"names of {','.join(SWAPPABLE)}, none with a part of itself")
    source = Run.open(source_dir)
    run = Run(config, run_dir, source.seeds, source.seed, devices)
    require_no_run(run_dir)
    changes = config_diff(source.config, config)

    def carried(state):
        return replay_read_as(state, rmr=config.rmr)

    if layout(jax.eval_shape(carried, source.state_shapes())) != layout(run.state_shapes()):
        raise RunError(f"branch of {source_dir}: {'; '.join(changes)} changes the training "
                       f"state's shapes; a branch may change only fields that keep them")
    state, it, first_goal = source.load()  # validates it before anything is written
    run.require_reaches(source_dir, it)  # before a donor's checkpoint is read
    state, best_from = carried(state), source
    if networks_from:
        donor = Run.open(networks_from)
        state = swap_into(donor, state, it, run, networks)
        changes = changes + [f"{', '.join(networks)} from {networks_from}"]
        best_from = donor if any(holds(n, BEST_MODEL_PART) for n in networks) else source
    if rekey is not None:
        state = state.replace(key=jax.vmap(jax.random.fold_in, (0, None))(state.key, rekey))
        changes = changes + [f"training key folded with {rekey}"]
    run.start_from(source_dir, state, it, first_goal, changes,
                   os.path.join(best_from.run_dir, BEST)
                   if best_from.config.select_episodes else None)
    return run


def branch_config(source_dir: str, agent: str | None, overrides: dict):
    """SOURCE's config for `agent` (its own fields with its name), with `overrides`."""
    config, _, _ = read_config(source_dir)
    if agent and agent != config.agent:
        config = for_agent(config, agent)
    base = {k: v for k, v in dataclasses.asdict(config).items() if k not in ("agent", "preset")}
    return make_config(config.preset, config.agent, **{**base, **overrides})


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="experiments/branch.py",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("source", metavar="SOURCE", help="the run directory to branch")
    parser.add_argument("--out", required=True, metavar="DIR")
    parser.add_argument("--agent", choices=sorted(AGENTS))
    parser.add_argument("--set", action="append", type=parse_override, metavar="FIELD=VALUE")
    parser.add_argument("--config", metavar="FILE.json")
    parser.add_argument("--networks-from", metavar="RUN")
    parser.add_argument("--networks", type=lambda text: tuple(text.split(",")), metavar="NAMES",
                        help=f"with --networks-from: comma-separated, of {','.join(SWAPPABLE)}")
    parser.add_argument("--rekey", type=int, metavar="N")
    parser.add_argument("--devices", default=1, metavar="all|N")
    args = parser.parse_args(argv)
    try:
        if args.networks and not args.networks_from:
            raise RunError("--networks goes with --networks-from RUN (the run they come from)")
        config = branch_config(args.source, args.agent, overrides_from(args))
        run = branch(args.source, config, args.out, args.devices,
                     networks_from=args.networks_from, networks=args.networks or NETWORKS,
                     rekey=args.rekey)
        print(f"branched {args.source} into {args.out}")
        return run.train(resume=True)
    except REFUSALS as exc:
        print(f"branch: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
