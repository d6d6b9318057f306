"""The real HFO server as an environment, through HFO's own Python API (`hfo.HFOEnvironment`).

    api = load_api(hfo_dir)                       # HFO_DIR/hfo, as HFO built it
    env = connect(api, hfo_dir, port=6000)        # the offense agent, low-level features
    counts = play(env, api, act, episodes=200)    # act(obs [59]) -> Action; rollout's counts
    quit_server(env, api)

The API is LARG/HFO's `hfo/hfo.py` (commit b8b2a1d): `connectToServer(feature_set,
config_dir, server_port, server_addr, team_name, play_goalie)`, `getState()`,
`act(action, *params)`, `step()` -> a status; episodes loop `while status == IN_GAME`
as in its `example/hfo_example_agent.py`. Its `connectToServer` ends the whole process
(`exit(1)`, `src/HFO.cpp`) when no server answers, so `connect` first asks the port
itself (`require_server`).

An Action becomes HFO's DASH(power, direction), TURN(direction), KICK(power,
direction), TACKLE(direction) or NOOP (`server_command`), each parameter clipped to
the range hfojax's environment clips it to (`actions.to_command`, then
`physics.cycle`). The agent library (mhauskn/librcsc d222758,
`rcsc/player/action_effector.cpp`) would otherwise wrap an out-of-range direction
(`AngleDeg`) where hfojax clips it, and warns of a negative kick power; in range, it
and hfojax treat a command alike (the turn's inertia factor, the kick's kickable test).

The observation is HFO's low-level feature vector as it comes: for one offense
agent and no other player it is hfojax's 59 features in the same order and encoding
(`hfojax.env.features`, HFO's `src/lowlevel_feature_extractor.cpp`), which `connect`
checks by its size.
"""

from __future__ import annotations

import importlib.util
import os
import socket
import sys
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from hfojax.env import actions, referee
from hfojax.env.actions import DASH, KICK, NOOP, TACKLE, TURN, Action
from hfojax.env.features import N_FEATURES
from hfojax.env.params import EnvParams, make_params
from hfojax.errors import InputError, require_int

# HFO's action constant (`hfo/hfo.py`) of each hfojax kind.
HFO_ACTIONS = {DASH: "DASH", TURN: "TURN", KICK: "KICK", TACKLE: "TACKLE", NOOP: "NOOP"}
LIBRARY_KICK_POWER = (0.0, 100.0)  # the agent library's kick power range (`actions.to_command`)
API_PACKAGE = "hfojax_hfo_api"  # the name HFO's `hfo` package is imported under (not `hfo`)
FORMATIONS = os.path.join("bin", "teams", "base", "config", "formations-dt")  # HFO's config_dir
OFFENSE_TEAM = "base_left"  # HFO's offense team, as its example agents join it
PROBE = b"(hfojax probe)"  # not an init: rcssserver answers "(error unknown_command)"
PROBE_TRIES, PROBE_SECONDS = 4, 0.5


class ServerCommand(NamedTuple):
    """What `HFOEnvironment.act` is called with: HFO's action name and its parameters."""

    name: str
    args: tuple[float, ...]
    invalid: bool  # the action was invalid (`actions.is_valid`) and became NOOP


def ranges(params: EnvParams) -> dict[int, tuple[tuple[float, float], ...]]:
    """Each kind's parameter ranges in `act`'s order (power, then direction): the
    server's dash power and angle, the moment range for a turn, a kick's and a tackle's
    direction (`physics.cycle`), and the library's kick power within the server's."""
    moment = (params.min_moment, params.max_moment)
    kick_power = (max(LIBRARY_KICK_POWER[0], params.min_kick_power),
                  min(LIBRARY_KICK_POWER[1], params.max_kick_power))
    return {DASH: ((params.min_dash_power, params.max_dash_power),
                   (params.min_dash_angle, params.max_dash_angle)),
            TURN: (moment,), KICK: (kick_power, moment), TACKLE: (moment,), NOOP: ()}


def server_command(action: Action, params: EnvParams | None = None) -> ServerCommand:
    """The HFO command of one Action, its parameters clipped as hfojax's environment
    clips them; an invalid action (unknown kind, a NaN or infinite parameter it uses)
    is NOOP, as in `actions.to_command`."""
    valid = bool(actions.is_valid(action))
    kind = int(action.kind) if valid else NOOP
    values = {DASH: (action.power, action.direction), KICK: (action.power, action.direction),
              TURN: (action.direction,), TACKLE: (action.direction,), NOOP: ()}[kind]
    bounds = ranges(make_params() if params is None else params)[kind]
    args = tuple(float(np.clip(float(v), lo, hi)) for v, (lo, hi) in zip(values, bounds))
    return ServerCommand(HFO_ACTIONS[kind], args, not valid)


def load_api(hfo_dir: str):
    """HFO's Python package `HFO_DIR/hfo` (hfo.py and the libhfo_c.so HFO's build puts
    beside it), imported under `API_PACKAGE`; InputError naming --hfo if it is not there."""
    init = os.path.join(hfo_dir, "hfo", "__init__.py")
    if not os.path.isdir(hfo_dir):
        raise InputError(f"--hfo {hfo_dir!r}: no such directory (give the root of a built "
                         "HFO tree: LARG/HFO, with hfo/hfo.py and bin/HFO)")
    if not os.path.isfile(init):
        raise InputError(f"--hfo {hfo_dir!r}: no hfo module there (hfo/__init__.py, "
                         "HFO's Python API); give the root of a built HFO tree")
    loaded = sys.modules.get(API_PACKAGE)
    if loaded is not None and loaded.__file__ == os.path.abspath(init):
        return loaded
    spec = importlib.util.spec_from_file_location(
        API_PACKAGE, os.path.abspath(init), submodule_search_locations=[os.path.dirname(
            os.path.abspath(init))])
    module = importlib.util.module_from_spec(spec)
    sys.modules[API_PACKAGE] = module
    try:
        spec.loader.exec_module(module)
    except (ImportError, OSError) as exc:  # OSError: ctypes finds no libhfo_c.so
        del sys.modules[API_PACKAGE]
        first = next((line for line in str(exc).splitlines() if line.strip()), "")
        raise InputError(f"--hfo {hfo_dir!r}: its hfo module does not load ({first.strip()}): "
                         "build HFO first (its hfo/libhfo_c.so)") from None
    missing = [n for n in ("HFOEnvironment", "LOW_LEVEL_FEATURE_SET", "IN_GAME",
                           "SERVER_DOWN", "QUIT", *HFO_ACTIONS.values(),
                           *referee.OUTCOME_NAMES.values()) if not hasattr(module, n)]
    if missing:
        del sys.modules[API_PACKAGE]
        raise InputError(f"--hfo {hfo_dir!r}: its hfo module lacks {', '.join(missing)} "
                         "(HFO's Python API, hfo/hfo.py)")
    return module


def require_server(host: str, port: int) -> None:
    """A soccer server answers on `host:port` (UDP): it replies to a message that is not
    an init (rcssserver's `Stadium::parsePlayerInit`), which joins no one. InputError
    naming --port if none does."""
    port = require_int("--port", port, 1, 65535)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.settimeout(PROBE_SECONDS)
        try:
            sock.connect((host, port))
            for _ in range(PROBE_TRIES):
                sock.send(PROBE)
                try:
                    if sock.recv(4096):
                        return
                except TimeoutError:
                    continue
        except OSError:  # refused (nothing on the port), or an unknown host
            pass
    raise InputError(f"--port {port}: no soccer server answers on {host}:{port} (start HFO "
                     f"first: HFO_DIR/bin/HFO --offense-agents 1 --fullstate --headless "
                     f"--port {port})")


def connect(api, hfo_dir: str, port: int, host: str = "localhost"):
    """An `HFOEnvironment` joined to the server on `host:port` as the offense agent, with
    low-level features; InputError if none answers there or its features are not 1v0's."""
    config_dir = os.path.join(hfo_dir, FORMATIONS)
    if not os.path.isdir(config_dir):
        raise InputError(f"--hfo {hfo_dir!r}: no {FORMATIONS} there (the team config HFO's "
                         "agents read); give the root of a built HFO tree")
    require_server(host, port)
    env = api.HFOEnvironment()
    env.connectToServer(api.LOW_LEVEL_FEATURE_SET, config_dir, port, host, OFFENSE_TEAM, False)
    size = env.getStateSize()
    if size != N_FEATURES:
        quit_server(env, api)
        raise InputError(f"--port {port}: the server gives {size} low-level features, hfojax's "
                         f"agents read {N_FEATURES} (HFO with --offense-agents 1 and no other "
                         "player)")
    return env


def play(env, api, act: Callable[[np.ndarray], Action], episodes: int,
         params: EnvParams | None = None) -> dict[str, Any]:
    """`episodes` whole episodes on the server, `act(getState())` each step; the counts of
    `hfojax.env.rollout` (`summary` reads them): episodes per outcome (HFO's status codes,
    which are referee's), the summed steps of goal episodes, the invalid actions.
    ConnectionError if the server goes down first."""
    episodes = require_int("--episodes", episodes, 1)
    params = make_params() if params is None else params
    outcome = {getattr(api, name): code for code, name in referee.OUTCOME_NAMES.items()}
    outcomes = np.zeros(len(referee.OUTCOME_NAMES), np.int64)
    goal_steps = invalid = 0
    for episode in range(episodes):
        status, steps = api.IN_GAME, 0
        while status == api.IN_GAME:
            command = server_command(act(env.getState()), params)
            env.act(getattr(api, command.name), *command.args)
            invalid += command.invalid
            status = env.step()
            steps += 1
        if status not in outcome:
            raise ConnectionError(
                f"the HFO server ended after {episode} of {episodes} episodes "
                f"({env.statusToString(status)}): start it with --trials unlimited (the "
                "default) and keep it running")
        outcomes[outcome[status]] += 1
        goal_steps += steps if outcome[status] == referee.GOAL else 0
    return {"outcomes": outcomes, "goal_steps": goal_steps, "invalid_actions": invalid}


def quit_server(env, api) -> None:
    """Leave the server: HFO's QUIT (the agent says bye), executed by one more step."""
    env.act(api.QUIT)
    env.step()
