"""Replay the golden trajectories recorded from the real soccer server.

    python -m hfojax.env.golden [FILE.jsonl[.gz] ...]

The golden replay: recordings of the real soccer server (`hfojax/env/recordings`,
its README says how they were made; the default files) are replayed against
hfojax's physics. Each episode is replayed open loop from `states[0]` with its recorded commands,
noise off, parameters from its file's header (`server_param`), and tackle
outcomes from `tackle_events`, through the same `hfojax.env.physics.cycle` that the
environment's `step` uses, but without HFO's episode rules (the recordings
come from the full-pitch server with its ordinary referee). Each step is
compared up to and including the first whose play mode is not `play_on` (or
whose referee message is a `drop_ball`, the server's answer to an untouched
ball going out: the play mode is `play_on` again in the same cycle). At that
step the referee has already moved the objects for the set play, so there only
the body angle and stamina are compared (and, for a goal, the positions: the
ball is still in the goal), plus the decisions: a goal is detected at the same
step, and for an out the ball leaves the pitch at the same step
(`hfojax.env.referee.ball_out_of_pitch`). Exits non-zero when any error exceeds its
tolerance or a decision differs.

rcssserver 19 (the recording server) splits a dash between two legs; when
stamina limits a dash the legs get unequal power and the body turns by itself.
HFO's server (15.x) has no legs and hfojax does not model them, so from the
first stamina-limited dash of an episode on (only the `stamina` episodes have
one) positions, velocities and the body angle are reported apart, in the
"two-leg" column, and do not count; stamina itself is compared throughout.
"""

from __future__ import annotations

import argparse
import gzip
import json
import os
import re
import sys
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from hfojax.env import physics, referee
from hfojax.errors import InputError
from hfojax.env.params import EnvParams, from_server_param

RECORDINGS = tuple(os.path.join(os.path.dirname(__file__), "recordings", f)
                   for f in ("hfo_public.jsonl.gz", "rcss19_public.jsonl.gz"))
TOLERANCES = {"pos": 1e-3, "vel": 1e-3, "body": 0.05, "stamina": 1.0}
_KINDS = {"dash": physics.DASH, "turn": physics.TURN, "kick": physics.KICK,
          "tackle": physics.TACKLE}
_GOAL_MODES = ("goal_l", "goal_r")
_OUT_PREFIXES = ("kick_in_", "goal_kick_", "corner_kick_")


class GoldenFormatError(InputError):
    """The file is not a golden trajectory file."""


def parse_command(text: str | None) -> tuple[int, float, float]:
    """'(dash 100 45)' -> (DASH, 100, 45); '(turn 30)' -> (TURN, 0, 30); None -> NOOP."""
    if text is None:
        return physics.NOOP, 0.0, 0.0
    m = re.fullmatch(r"\((\w+)((?:\s+[-+0-9.eE]+)*)\)", text.strip())
    if not m or m.group(1) not in _KINDS:
        raise GoldenFormatError(f"unknown command {text!r}")
    kind = _KINDS[m.group(1)]
    args = [float(a) for a in m.group(2).split()]
    if kind == physics.DASH:
        return kind, args[0], args[1] if len(args) > 1 else 0.0
    if kind == physics.KICK:
        return kind, args[0], args[1]
    return kind, 0.0, args[0]


def _world(state: dict) -> physics.World:
    p, b = state["player"], state["ball"]
    f32 = np.float32
    return physics.World(
        player_pos=np.array([p["x"], p["y"]], f32), player_vel=np.array([p["vx"], p["vy"]], f32),
        body=f32(p["body"]), stamina=f32(p["stamina"]), effort=f32(p["effort"]),
        recovery=f32(p["recovery"]), capacity=f32(p["stamina_capacity"]), frozen=np.int32(0),
        ball_pos=np.array([b["x"], b["y"]], f32), ball_vel=np.array([b["vx"], b["vy"]], f32))


def _mode(state: dict) -> str:
    """The play mode of a recorded step, or `drop_ball` when the referee dropped it."""
    if state["pmode"] == "play_on" and any("referee drop_ball" in h for h in state["hear"]):
        return "drop_ball"
    return state["pmode"]


def _first_stamina_limited_dash(episode: dict, parsed, end: int, params: EnvParams) -> int:
    """Index of the first dash whose power the stamina cuts (or `end`)."""
    for k, (kind, power, _) in enumerate(parsed[:end]):
        need = float(physics.dash_stamina_need(power, params)[0])
        stamina = episode["states"][k]["player"]["stamina"]
        if kind == physics.DASH and need > stamina + float(params.extra_stamina):
            return k
    return end


def _tackle_draws(episode: dict) -> np.ndarray:
    """Per command, the success draw that reproduces the recorded tackle outcome."""
    draws = np.ones(len(episode["commands"]), np.float32)
    for event in episode.get("tackle_events", []):
        if event["outcome"] == "fail_random":
            draws[event["k"]] = 0.0
    return draws


@jax.jit
def _rollout(world: physics.World, commands: physics.Command, draws, params: EnvParams):
    def body(carry, xs):
        world, prev_ball = carry
        command, draw = xs
        u = jnp.zeros(physics.N_DRAWS).at[physics.U_TACKLE].set(draw)
        world, events = physics.cycle(u, world, command, params)
        goal = referee.goal_side(prev_ball, world.ball_pos, params)
        out = referee.ball_out_of_pitch(world.ball_pos, params)
        return (world, world.ball_pos), (world, goal, out)

    _, (worlds, goals, outs) = jax.lax.scan(body, (world, world.ball_pos), (commands, draws))
    return worlds, goals, outs


@dataclass
class CategoryResult:
    episodes: int = 0
    pos: float = 0.0
    vel: float = 0.0
    body: float = 0.0
    stamina: float = 0.0
    two_leg_pos: float = 0.0
    decisions_ok: bool = True
    failures: list = field(default_factory=list)

    def ok(self) -> bool:
        return self.decisions_ok and all(
            getattr(self, k) <= tol for k, tol in TOLERANCES.items())


def _angle_error(a, b):
    return np.abs((np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0)


def replay_episode(episode: dict, params: EnvParams) -> dict:
    """Replay one episode; returns its max errors and whether the decisions matched."""
    states = episode["states"]
    parsed = [parse_command(c) for c in episode["commands"]]
    commands = physics.Command(
        kind=jnp.asarray([c[0] for c in parsed], jnp.int32),
        power=jnp.asarray([c[1] for c in parsed], jnp.float32),
        direction=jnp.asarray([c[2] for c in parsed], jnp.float32))
    worlds, goals, outs = _rollout(_world(states[0]), commands, _tackle_draws(episode), params)
    worlds, goals, outs = jax.tree.map(np.asarray, (worlds, goals, outs))
    modes = [_mode(s) for s in states[1:]]
    last = next((i for i, m in enumerate(modes) if m != "play_on"), len(modes) - 1)
    sl = slice(0, last + 1)
    moved = modes[last] != "play_on" and modes[last] not in _GOAL_MODES
    legs = _first_stamina_limited_dash(episode, parsed, last + 1, params)
    pos_sl = slice(0, min(legs, last if moved else last + 1))
    vel_sl = slice(0, min(legs, last if modes[last] != "play_on" else last + 1))
    body_sl = slice(0, min(legs, last + 1))
    rec = {
        "player_pos": np.array([[s["player"]["x"], s["player"]["y"]] for s in states[1:]]),
        "player_vel": np.array([[s["player"]["vx"], s["player"]["vy"]] for s in states[1:]]),
        "body": np.array([s["player"]["body"] for s in states[1:]]),
        "stamina": np.array([s["player"]["stamina"] for s in states[1:]]),
        "ball_pos": np.array([[s["ball"]["x"], s["ball"]["y"]] for s in states[1:]]),
        "ball_vel": np.array([[s["ball"]["vx"], s["ball"]["vy"]] for s in states[1:]]),
    }

    def err(name, s):
        diff = np.abs(getattr(worlds, name)[s] - rec[name][s])
        return float(diff.max()) if diff.size else 0.0

    result = {
        "pos": max(err("player_pos", pos_sl), err("ball_pos", pos_sl)),
        "vel": max(err("player_vel", vel_sl), err("ball_vel", vel_sl)),
        "body": float(_angle_error(worlds.body[body_sl], rec["body"][body_sl]).max())
        if legs else 0.0,
        "stamina": err("stamina", sl),
        "two_leg_pos": err("player_pos", slice(legs, last + 1)),
    }
    rec_goal = np.array([{"goal_l": 1, "goal_r": -1}.get(m, 0) for m in modes])
    rec_out = np.array([m.startswith(_OUT_PREFIXES) or m == "drop_ball" for m in modes])
    sim_goal = np.asarray(goals)[sl]
    sim_out = np.asarray(outs)[sl] & (sim_goal == 0)
    # The simulated decision must come at the recorded step and not before.
    result["decisions_ok"] = bool(np.array_equal(sim_goal, rec_goal[sl])
                                  and np.array_equal(sim_out, rec_out[sl]))
    return result


def load(path: str) -> tuple[dict, list[dict]]:
    """Read a golden file: (header, episodes). Raises GoldenFormatError."""
    try:
        with (gzip.open if path.endswith(".gz") else open)(path, "rt") as f:
            lines = [json.loads(line) for line in f if line.strip()]
    except (OSError, EOFError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise GoldenFormatError(f"{path}: not a golden JSON Lines file ({exc})") from exc
    if not lines or not isinstance(lines[0], dict) or lines[0].get("type") != "header" \
            or "server_param" not in lines[0]:
        raise GoldenFormatError(f"{path}: the first line is not a golden header with server_param")
    if not isinstance(lines[0]["server_param"], dict):
        raise GoldenFormatError(f"{path}: server_param is not an object")
    episodes = lines[1:]
    if not episodes:
        raise GoldenFormatError(f"{path}: no episodes after the header")
    for ep in episodes:
        if not isinstance(ep, dict) or not {"commands", "states", "category"} <= set(ep):
            raise GoldenFormatError(f"{path}: an episode line lacks commands/states/category")
        if not all(isinstance(st, dict) and isinstance(st.get("player"), dict)
                   and isinstance(st.get("ball"), dict) for st in ep["states"]):
            raise GoldenFormatError(f"{path}: episode {ep.get('id')}: a state lacks player/ball")
        if len(ep["states"]) != len(ep["commands"]) + 1:
            raise GoldenFormatError(f"{path}: episode {ep.get('id')} needs len(states) = "
                                    "len(commands) + 1")
    return lines[0], episodes


def replay_file(path: str) -> dict[str, CategoryResult]:
    """Replay every episode of a golden file; results by category."""
    header, episodes = load(path)
    try:
        params = from_server_param(header["server_param"])
    except ValueError as exc:
        raise GoldenFormatError(f"{path}: server_param: {exc}") from None
    results: dict[str, CategoryResult] = {}
    for episode in episodes:
        r = replay_episode(episode, params)
        cat = results.setdefault(episode["category"], CategoryResult())
        cat.episodes += 1
        for k in (*TOLERANCES, "two_leg_pos"):
            setattr(cat, k, max(getattr(cat, k), r[k]))
        cat.decisions_ok &= r["decisions_ok"]
        if not r["decisions_ok"] or any(r[k] > tol for k, tol in TOLERANCES.items()):
            cat.failures.append((episode.get("id"), r))
    return results


def format_table(path: str, results: dict[str, CategoryResult]) -> str:
    rows = [f"{path}", f"{'category':<12}{'eps':>4}{'pos m':>11}{'vel m/c':>11}"
            f"{'body deg':>11}{'stamina':>10}  decisions  ok   two-leg pos m (not counted)"]
    for cat, r in results.items():
        rows.append(f"{cat:<12}{r.episodes:>4}{r.pos:>11.2e}{r.vel:>11.2e}{r.body:>11.2e}"
                    f"{r.stamina:>10.3f}  {'match' if r.decisions_ok else 'DIFFER':<9}  "
                    f"{'yes' if r.ok() else 'NO ':<4} {r.two_leg_pos:.2e}")
        for ep_id, er in r.failures:
            rows.append(f"    failed: {ep_id} {er}")
    return "\n".join(rows)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hfojax.env.golden", description=__doc__.split("\n\n")[0])
    parser.add_argument("files", nargs="*", metavar="FILE.jsonl",
                        help="golden files, .jsonl or .jsonl.gz (default: hfojax/env/recordings')")
    args = parser.parse_args(argv)
    args.files = args.files or list(RECORDINGS)
    ok = True
    for path in args.files:
        try:
            results = replay_file(path)
        except (GoldenFormatError, KeyError, TypeError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(format_table(path, results))
        ok &= all(r.ok() for r in results.values())
    print("all categories within tolerance" if ok else "FAILED: some category is out of tolerance")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
