"""The `hfojax` command: train, evaluate, reproduce (the paper's Table 1), render, play-hfo.

    hfojax train --agent ce-rmr --preset quick --seeds 5 --out runs/ce-rmr
    hfojax train --resume runs/ce-rmr [--set train_iters=N]
    hfojax evaluate runs/ce-rmr --episodes 1000 [--model best]
    hfojax reproduce --preset quick --out runs/quick
    hfojax render runs/ce-rmr --episodes 3 --out agent.gif [--model best]
    hfojax play-hfo runs/ce-rmr --hfo HFO_DIR --port 6000 --episodes 200 [--model best]

Errors a user can cause (a wrong name, a missing or foreign run directory, a
corrupt checkpoint, a bad value) print one line and exit non-zero.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys

from hfojax.learner.config import FIELDS
from hfojax.learner.presets import AGENTS, PRESETS, make_config, require_overrides


class CliError(Exception):
    pass


def parse_override(text: str):
    """`--set name=value`: value parsed as JSON, else taken as a string."""
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"--set takes name=value, got {text!r}")
    name, raw = text.split("=", 1)
    if name not in FIELDS:
        raise argparse.ArgumentTypeError(f"unknown config field {name!r}")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return name, tuple(value) if isinstance(value, list) else value


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be >= 1")
    return value


def overrides_from(args, base=None) -> dict:
    """Config fields: `base`'s, then --config's JSON file's, then --set's (which win)."""
    overrides, file_values = dict(args.set or []), {}
    if args.config:
        try:
            with open(args.config) as f:
                file_values = json.load(f)
        except (OSError, ValueError) as exc:  # not JSON, or not UTF-8
            raise CliError(f"--config {args.config}: {exc}") from None
        if not isinstance(file_values, dict):
            raise CliError(f"--config {args.config}: expected a JSON object of config fields")
        unknown = sorted(set(file_values) - set(FIELDS))
        if unknown:
            raise CliError(f"--config {args.config}: unknown field(s) {', '.join(unknown)}")
    return require_overrides({**(base or {}), **file_values, **overrides})


def _config_from(args):
    return make_config(args.preset, args.agent, **overrides_from(args))


def _resumed_config(run_dir: str, args):
    """The config of the run in `run_dir` with this command's --set / --config changes
    (`Run` refuses all but train_iters)."""
    from hfojax.runs.config_record import read_config

    config, _, _ = read_config(run_dir)
    for flag in ("preset", "agent"):
        if getattr(args, flag) and getattr(args, flag) != getattr(config, flag):
            raise CliError(f"--{flag} {getattr(args, flag)}: {run_dir} keeps its {flag} "
                           f"({getattr(config, flag)})")
    base = {k: v for k, v in dataclasses.asdict(config).items() if k not in ("agent", "preset")}
    return make_config(config.preset, config.agent, **overrides_from(args, base))


def cmd_train(args) -> int:
    from hfojax.runs import processes
    from hfojax.runs.config_record import seed_slice
    from hfojax.runs.files import holds_run
    from hfojax.runs.run import Run

    if args.coordinator:  # before JAX is first used
        processes.join(args.coordinator, args.num_processes, args.process_id)
    elif args.num_processes is not None or args.process_id is not None:
        raise CliError("--num-processes and --process-id go with --coordinator HOST:PORT")
    devices = args.devices or ("all" if processes.count() > 1 else 1)
    if args.resume:
        if args.seeds is not None or args.seed is not None or args.seed_slice is not None:
            raise CliError("--resume takes the seeds of the run it resumes: no --seeds, "
                           "--seed or --seed-slice")
        return Run.open(args.resume, _resumed_config(args.resume, args),
                        devices).train(resume=True)
    if not args.out:
        raise CliError("train needs --out DIR (or --resume DIR)")
    args.agent, args.preset = args.agent or "ce-rmr", args.preset or "quick"
    config = _config_from(args)
    seeds, seed = args.seeds or 1, args.seed or 0
    held = seed_slice(args.seed_slice, seeds)
    # every process looks before any writes (any_process waits for all)
    if processes.any_process(holds_run(args.out)):
        raise CliError(f"{args.out} already holds a run; use --resume {args.out} or another --out")
    run = Run(config, args.out, seeds, seed, devices, held)  # checks --devices
    run.require_memory()
    if processes.is_writer():
        which = (f"{seeds} seed(s)" if held is None else
                 f"seeds {held[0]} to {held[1] - 1} of {seeds}")
        padding = ("" if run.placement.padded == 0 else
                   f" ({run.placement.padded} padding seed(s) beside them over "
                   f"{run.mesh.size} devices, their results dropped)")
        print(f"training {which} of {config.agent} ({config.preset}) into {args.out}{padding}")
    return run.train()


def cmd_evaluate(args) -> int:
    from hfojax.runs.evaluation import evaluate_run

    result = evaluate_run(args.run_dir, args.episodes, model=args.model)
    selected = result.get("selected_iteration")
    for s, (rate, steps) in enumerate(zip(result["success_rate"], result["steps_to_goal"])):
        kept = f"  (kept at iteration {selected[s]})" if selected else ""
        print(f"seed {s}: success rate {rate:.3f}  steps to goal {steps:.1f}{kept}")
    return 0


def _default_jobs(n_agents: int) -> int:
    """One agent per CPU core on a CPU-only machine; one at a time on an accelerator."""
    import jax

    if jax.default_backend() != "cpu":
        return 1
    return max(1, min(n_agents, len(os.sched_getaffinity(0))))


def cmd_reproduce(args) -> int:
    from hfojax.study.reproduce import reproduce

    jobs = args.jobs or _default_jobs(len(args.agents))
    reproduce(args.preset, args.out, rounds=args.rounds, episodes=args.episodes,
              agents=args.agents, overrides=overrides_from(args), devices=args.devices,
              jobs=jobs, extend=args.extend)
    return 0


def cmd_render(args) -> int:
    import jax
    import numpy as np

    from hfojax.env import render
    from hfojax.runs.run import Run
    from hfojax.learner.evaluation import greedy_policy

    folder = os.path.dirname(os.path.abspath(args.out))
    if not args.out.lower().endswith(".gif"):  # checked before the episodes are played
        raise CliError(f"--out {args.out}: must name a .gif file")
    if not os.path.isdir(folder):
        raise CliError(f"--out {args.out}: no directory {folder}")
    run = Run.open(args.run_dir)
    if not 0 <= args.seed_index < run.seeds:
        raise CliError(f"--seed-index {args.seed_index} is not in [0, {run.seeds - 1}]")
    config = run.config
    actors, _, _ = run.exploiters(args.model)
    trainer = run.learner
    actor_params = jax.tree.map(lambda x: x[args.seed_index], actors)
    policy = greedy_policy(config)

    frames = []
    for e in range(args.episodes):
        states = render.record_episode(trainer.env, policy, jax.random.PRNGKey(e), trainer.params,
                                       config.frames_per_trial + 1, policy_params=actor_params)
        frames.append(states)
    stacked = jax.tree.map(lambda *xs: np.concatenate(xs), *frames)
    n = render.render_episode(stacked, trainer.params, args.out,
                              title=f"{config.agent} exploiter ({args.model})")
    episodes = f"{args.episodes} episode" + ("s" if args.episodes != 1 else "")
    print(f"wrote {args.out} ({n} frames, {episodes})")
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage block); `--help` is unchanged."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="hfojax", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def override_args(p):
        p.add_argument("--set", action="append", type=parse_override, metavar="FIELD=VALUE",
                       help="override one Config field (JSON value), repeatable")
        p.add_argument("--config", metavar="FILE.json",
                       help="a JSON object of Config fields (--set wins over it)")

    def config_args(p, defaults: bool):
        p.add_argument("--agent", choices=sorted(AGENTS), default="ce-rmr" if defaults else None)
        p.add_argument("--preset", choices=sorted(PRESETS), default="quick" if defaults else None)
        override_args(p)

    def model_arg(p):
        p.add_argument("--model", choices=["last", "best"], default="last",
                       help="the last exploiter (the checkpoint's) or the best that selection "
                            "kept (Config.select_episodes > 0)")

    p = sub.add_parser("train", help="train N seeds in one vmapped program, in chunks")
    config_args(p, defaults=False)
    p.add_argument("--seeds", type=_positive, help="seeds trained at once, vmapped (default 1)")
    p.add_argument("--seed", type=int,
                   help="base random seed (default 0): seed i of N trains from split(PRNGKey(SEED), N)[i], "
                        "so --seeds 2 shares the first 2 keys of --seeds 5 (reproduce's rounds: "
                        "--seed 0), and --seed 1 is not round 1")
    p.add_argument("--out", metavar="DIR")
    p.add_argument("--resume", metavar="DIR",
                   help="continue a run from its last checkpoint; with --set train_iters=N, "
                        "train it to N iterations")
    p.add_argument("--seed-slice", metavar="A:B",
                   help="train seeds A to B-1 of --seeds N alone, their metrics rows numbered "
                        "as in the whole run; its numbers bit for bit where each device "
                        "computes as many seeds at once as there")
    p.add_argument("--devices", default=None, metavar="all|N",
                   help="shard the seeds (or, for one seed, the environments) over devices "
                        "(default 1; over several processes 'all', and N takes N/P of each)")
    p.add_argument("--coordinator", metavar="HOST:PORT|auto",
                   help="one run over several processes (hosts): process 0's address, the "
                        "same in every process's command; 'auto': JAX's cluster detection "
                        "(SLURM, Open MPI)")
    p.add_argument("--num-processes", type=_positive, help="with --coordinator HOST:PORT")
    p.add_argument("--process-id", type=int, help="this process's, 0 to --num-processes - 1")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("evaluate", help="greedy test episodes of a run's exploiters")
    p.add_argument("run_dir")
    p.add_argument("--episodes", type=_positive, default=1000)
    model_arg(p)
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("reproduce", help="the paper's Table 1 and figures")
    p.add_argument("--preset", choices=sorted(PRESETS), default="quick")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--rounds", type=_positive, default=5)
    p.add_argument("--episodes", type=_positive, default=1000, help="test episodes per round")
    p.add_argument("--agents", nargs="+", choices=sorted(AGENTS),
                   default=["ddpg", "ce", "ce-rmr", "ddpg-shaped"])
    override_args(p)
    p.add_argument("--devices", default=1, metavar="all|N", help="shard the rounds over devices")
    p.add_argument("--jobs", type=_positive, default=None,
                   help="agents trained at a time, each in its own process pinned to its "
                        "share of the CPU cores (default: one per core on a CPU, else 1)")
    p.add_argument("--extend", metavar="DIR", default=None,
                   help="go on from the runs of a finished shorter study of the same learner "
                        "(--preset long --extend runs/quick trains only the iterations "
                        "after quick's)")
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser("render", help="a GIF of a trained exploiter playing")
    p.add_argument("run_dir")
    p.add_argument("--episodes", type=_positive, default=3)
    p.add_argument("--seed-index", type=int, default=0, help="which seed of the run")
    model_arg(p)
    p.add_argument("--out", required=True, metavar="FILE.gif")
    p.set_defaults(func=cmd_render)
    from hfojax.runs import play_hfo

    play_hfo.add_parser(sub)
    return parser


def main(argv=None) -> int:
    """The command; `argv` None: this process is it (sys.argv), and a Ctrl-C ends it at once."""
    from hfojax.errors import REFUSALS, device_errors

    args = build_parser().parse_args(argv)
    try:
        with device_errors("the sizes in the run's config.json, --episodes"):
            return args.func(args)
    except (CliError, *REFUSALS) as exc:
        print(f"hfojax {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # outside training's own handler: evaluate, or a second Ctrl-C
        print(f"hfojax {args.command}: interrupted", file=sys.stderr)
        if argv is None:  # a compiled program still running would hold a normal exit
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(130)
        return 130


if __name__ == "__main__":
    sys.exit(main())
