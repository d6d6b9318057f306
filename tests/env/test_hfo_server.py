"""The HFO server adapter: actions as HFO's commands, clipped as hfojax's environment clips
them; loading HFO's API; asking a port for a server (`hfojax.env.wrappers.hfo_server`)."""

import socket

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hfojax.env import actions
from hfojax.env.actions import DASH, KICK, NOOP, TACKLE, TURN, Action
from hfojax.env.environment import HFOEnv
from hfojax.env.params import make_params
from hfojax.env.wrappers import hfo_server
from hfojax.errors import InputError
from tests import hfo_standin
from tests.ports import free_port

NAN, INF = float("nan"), float("inf")
KINDS = {name: kind for kind, name in hfo_server.HFO_ACTIONS.items()}


def act(kind, power=0.0, direction=0.0):
    return Action(kind=jnp.int32(kind), power=jnp.float32(power), direction=jnp.float32(direction))


@pytest.mark.parametrize("action,expected", [
    (act(DASH, 55.0, -30.0), ("DASH", (55.0, -30.0))),
    (act(DASH, -70.0, 90.0), ("DASH", (-70.0, 90.0))),  # the server's backward dash
    (act(TURN, 99.0, 70.0), ("TURN", (70.0,))),  # a turn has no power
    (act(KICK, 80.0, 12.0), ("KICK", (80.0, 12.0))),
    (act(TACKLE, 3.0, -150.0), ("TACKLE", (-150.0,))),
    (act(NOOP, 5.0, 5.0), ("NOOP", ())),
])
def test_each_kind_is_hfos_command(action, expected):
    assert hfo_server.server_command(action) == (*expected, False)


@pytest.mark.parametrize("action,expected", [
    (act(DASH, 150.0, 200.0), ("DASH", (100.0, 180.0))),
    (act(DASH, -150.0, -400.0), ("DASH", (-100.0, -180.0))),
    (act(TURN, 0.0, 400.0), ("TURN", (180.0,))),
    (act(TURN, 0.0, -181.0), ("TURN", (-180.0,))),
    (act(KICK, -20.0, 270.0), ("KICK", (0.0, 180.0))),  # HFO warns of a negative kick power
    (act(KICK, 130.0, -270.0), ("KICK", (100.0, -180.0))),
    (act(TACKLE, 0.0, 250.0), ("TACKLE", (180.0,))),
    (act(TACKLE, 0.0, -1e6), ("TACKLE", (-180.0,))),
])
def test_out_of_range_parameters_are_clipped(action, expected):
    assert hfo_server.server_command(action) == (*expected, False)


def test_ranges_follow_the_server_params():
    params = make_params(min_dash_power=0.0, max_kick_power=50.0, max_moment=90.0)
    assert hfo_server.server_command(act(DASH, -40.0, 0.0), params).args == (0.0, 0.0)
    assert hfo_server.server_command(act(KICK, 80.0, 120.0), params).args == (50.0, 90.0)
    assert hfo_server.server_command(act(TURN, 0.0, 120.0), params).args == (90.0,)


@pytest.mark.parametrize("action", [
    act(DASH, NAN, 0.0), act(KICK, 50.0, INF), act(TURN, 0.0, NAN), act(TACKLE, 0.0, -INF),
    act(-1), act(7),
])
def test_an_invalid_action_is_noop(action):
    assert hfo_server.server_command(action) == ("NOOP", (), True)


def test_an_unused_non_finite_parameter_is_harmless():
    assert hfo_server.server_command(act(TURN, NAN, 10.0)) == ("TURN", (10.0,), False)


@pytest.mark.parametrize("scores,name", [
    ([0.9, -1.0, 0.0, -0.5], "DASH"), ([0.0, 0.9, -1.0, -0.5], "TURN"),
    ([0.0, -1.0, 0.9, -0.5], "KICK"), ([0.0, -1.0, -0.5, 0.9], "TACKLE"),
])
def test_four_kinds_from_the_flat_layout(scores, name):
    # params: dash power, dash dir, turn dir, kick power, kick dir, tackle dir
    flat = jnp.asarray(scores + [250.0, -30.0, 70.0, -80.0, 12.0, -190.0], jnp.float32)
    expected = {"DASH": (100.0, -30.0), "TURN": (70.0,), "KICK": (0.0, 12.0),
                "TACKLE": (-180.0,)}[name]
    assert hfo_server.server_command(actions.from_flat(flat, 4)) == (name, expected, False)


def test_non_finite_scores_are_noop():
    flat = jnp.asarray([NAN, 0.0, 0.0, 50.0, 0.0, 0.0, 50.0, 0.0], jnp.float32)
    assert hfo_server.server_command(actions.from_flat(flat, 3)) == ("NOOP", (), True)


def test_the_clipped_command_plays_as_the_environment_plays_the_action():
    """Whatever the action, the environment stepped with its clipped HFO command reaches the
    same state as with the action itself: the clipping loses nothing hfojax would use."""
    env, params = HFOEnv(4), make_params()
    step = jax.jit(env.step)
    key = jax.random.PRNGKey(3)
    _, state = env.reset(key, params)
    rng = np.random.default_rng(0)
    for i in range(300):
        key, k_step = jax.random.split(key)
        if i % 3 == 0:  # the ball at the player's feet, the player moving: kicks and tackles act
            state = state.replace(world=state.world.replace(
                ball_pos=state.world.player_pos + jnp.asarray([0.6, 0.1]),
                player_vel=jnp.asarray([0.3, -0.2])))
        action = act(rng.integers(0, 4), rng.uniform(-300, 300), rng.uniform(-720, 720))
        command = hfo_server.server_command(action)
        kind = KINDS[command.name]
        sent = act(kind, command.args[0] if kind in (DASH, KICK) else 0.0, command.args[-1])
        obs_a, state_a, *_ = step(k_step, state, action, params)
        obs_b, *_ = step(k_step, state, sent, params)
        np.testing.assert_array_equal(np.asarray(obs_a), np.asarray(obs_b))
        state = state_a


def test_load_api_refuses_what_is_no_built_hfo(tmp_path):
    with pytest.raises(InputError, match="no such directory"):
        hfo_server.load_api(str(tmp_path / "nowhere"))
    with pytest.raises(InputError, match="no hfo module there"):
        hfo_server.load_api(str(tmp_path))
    broken = tmp_path / "broken"
    (broken / "hfo").mkdir(parents=True)
    (broken / "hfo" / "__init__.py").write_text(
        "from ctypes import cdll\ncdll.LoadLibrary('/nonexistent/libhfo_c.so')\n")
    with pytest.raises(InputError, match="does not load .*build HFO first") as exc:
        hfo_server.load_api(str(broken))
    assert "\n" not in str(exc.value)


def test_load_api_reads_the_tree(tmp_path):
    api = hfo_server.load_api(hfo_standin.make_tree(tmp_path / "HFO"))
    assert api.HFOEnvironment is hfo_standin.HFOEnvironment and api.KICK == 3


def test_require_server_asks_the_port():
    with hfo_standin.Server() as server:
        hfo_server.require_server("localhost", server.port)
    port = free_port(socket.SOCK_DGRAM)
    with pytest.raises(InputError, match=f"--port {port}: no soccer server answers"):
        hfo_server.require_server("localhost", port)
    with pytest.raises(InputError, match="--port"):
        hfo_server.require_server("localhost", 70000)
