"""A stand-in for HFO's Python API (LARG/HFO b8b2a1d, `hfo/hfo.py`), played by hfojax's own
environment, so `hfojax play-hfo` runs end to end with no server.

`make_tree(dir)` lays out what `play-hfo --hfo DIR` reads of a built HFO tree: the
`hfo` package (here: this module) and the team config directory. `Server()` answers
UDP on a free port as rcssserver answers a message that is not an init. An
`HFOEnvironment` plays `HFOEnv` one episode at a time with the commands it receives,
which must lie in HFO's documented ranges (`src/common.hpp`); `TRIALS` > 0 ends the
server after that many episodes, as HFO's --trials does.
"""

from __future__ import annotations

import os
import socket
import threading

import jax
import jax.numpy as jnp
import numpy as np

from hfojax.env import referee
from hfojax.env.actions import DASH as J_DASH, KICK as J_KICK, NOOP as J_NOOP
from hfojax.env.actions import TACKLE as J_TACKLE, TURN as J_TURN, Action
from hfojax.env.environment import HFOEnv
from hfojax.env.params import make_params

LOW_LEVEL_FEATURE_SET, HIGH_LEVEL_FEATURE_SET = 0, 1
DASH, TURN, TACKLE, KICK, NOOP, QUIT = 0, 1, 2, 3, 13, 14
IN_GAME, GOAL, CAPTURED_BY_DEFENSE, OUT_OF_BOUNDS, OUT_OF_TIME, SERVER_DOWN = range(6)
STATUS_STRINGS = {IN_GAME: "InGame", GOAL: "Goal", CAPTURED_BY_DEFENSE: "CapturedByDefense",
                  OUT_OF_BOUNDS: "OutOfBounds", OUT_OF_TIME: "OutOfTime",
                  SERVER_DOWN: "ServerDown"}
# Per HFO action: hfojax's kind and the documented range of each parameter.
ACTIONS = {DASH: (J_DASH, ((-100.0, 100.0), (-180.0, 180.0))), TURN: (J_TURN, ((-180.0, 180.0),)),
           TACKLE: (J_TACKLE, ((-180.0, 180.0),)), KICK: (J_KICK, ((0.0, 100.0), (-180.0, 180.0))),
           NOOP: (J_NOOP, ()), QUIT: (J_NOOP, ())}
PARAMS = make_params()  # the episodes' rules; a test may set shorter ones
TRIALS = -1
LISTENING: set[int] = set()  # the ports a Server answers on
connections: list[HFOEnvironment] = []  # every environment connected, for a test to read

_env = HFOEnv(4)
_step = jax.jit(_env.step)
_reset = jax.jit(_env.reset)


class Server:
    """A UDP port on localhost that answers every datagram with rcssserver's
    "(error unknown_command)"; a context manager (`port` while it runs)."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("localhost", 0))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)

    def _serve(self):
        while not self._stop.is_set():
            try:
                _, addr = self.sock.recvfrom(4096)
            except TimeoutError:
                continue
            self.sock.sendto(b"(error unknown_command)", addr)

    def __enter__(self):
        LISTENING.add(self.port)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        LISTENING.discard(self.port)
        self._stop.set()
        self._thread.join()
        self.sock.close()


def make_tree(root) -> str:
    """An HFO tree at `root` whose `hfo` package is this module; `root` as a str."""
    os.makedirs(os.path.join(root, "hfo"))
    os.makedirs(os.path.join(root, "bin", "teams", "base", "config", "formations-dt"))
    with open(os.path.join(root, "hfo", "__init__.py"), "w") as f:
        f.write("from tests.hfo_standin import *  # noqa: F403\n")
    return str(root)


class HFOEnvironment:
    """HFO's agent API over one `HFOEnv` episode at a time (its auto-reset carries the body
    angle over, as HFO's reset does)."""

    def __init__(self):
        self.commands: list[tuple[int, tuple[float, ...]]] = []
        self.episodes = 0
        self.alive = False
        self._action = (NOOP, ())

    def connectToServer(self, feature_set=LOW_LEVEL_FEATURE_SET,
                        config_dir="bin/teams/base/config/formations-dt", server_port=6000,
                        server_addr="localhost", team_name="base_left", play_goalie=False,
                        record_dir=""):
        assert feature_set == LOW_LEVEL_FEATURE_SET and os.path.isdir(config_dir)
        assert server_port in LISTENING, "HFO's connectToServer exits the process here"
        assert (team_name, play_goalie) == ("base_left", False)
        self.key = jax.random.PRNGKey(0)
        self.key, k = jax.random.split(self.key)
        self.obs, self.state = _reset(k, PARAMS)
        self.alive = True
        connections.append(self)

    def getStateSize(self):
        return int(self.obs.shape[0])

    def getState(self, state_data=None):
        return np.asarray(self.obs, np.float32)

    def act(self, action_type, *args):
        kind, ranges = ACTIONS[action_type]
        assert len(args) == len(ranges), f"action {action_type} takes {len(ranges)} params"
        for value, (lo, hi) in zip(args, ranges):
            assert lo <= value <= hi, f"action {action_type}: {value} outside [{lo}, {hi}]"
        self.commands.append((action_type, tuple(args)))
        self._action = (action_type, tuple(float(a) for a in args))

    def step(self):
        action_type, args = self._action
        self._action = (NOOP, ())
        if action_type == QUIT:
            self.alive = False
        if not self.alive:
            return SERVER_DOWN
        kind, _ = ACTIONS[action_type]
        power = args[0] if action_type in (DASH, KICK) else 0.0
        action = Action(kind=jnp.int32(kind), power=jnp.float32(power),
                        direction=jnp.float32(args[-1] if args else 0.0))
        self.key, k = jax.random.split(self.key)
        self.obs, self.state, _, _, _, info = _step(k, self.state, action, PARAMS)
        status = int(info["outcome"])
        if status != referee.IN_GAME:
            self.episodes += 1
            self.alive = TRIALS < 0 or self.episodes < TRIALS
        return status

    def statusToString(self, status):
        return STATUS_STRINGS[status]
