"""Parametrised actions: the flat actor layout, bounds, and the agent library's rewrite.

Expectations from HFO_DOMAIN.md ("Actions" and the agent-library paragraph at the
end of "One cycle") and the layout documented in `hfojax.env.actions`.
"""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hfojax.env import actions, physics
from hfojax.env.actions import DASH, KICK, NOOP, TACKLE, TURN, Action
from hfojax.env.params import make_params

P = make_params(noise=False)
P_RAW = make_params(noise=False, agent_library=False)
NAN, INF = float("nan"), float("inf")

_to_command = jax.jit(actions.to_command)
_from_flat = jax.jit(actions.from_flat, static_argnums=1)
_cycle = jax.jit(physics.cycle)
_is_valid = jax.jit(actions.is_valid)
U0 = jnp.zeros(physics.N_DRAWS)


def act(kind, power=0.0, direction=0.0):
    return Action(kind=jnp.int32(kind), power=jnp.float32(power), direction=jnp.float32(direction))


def world(player_vel=(0.0, 0.0), ball_dist=0.7, frozen=0):
    # player at (10, 0) facing 0; the ball straight ahead at `ball_dist`
    w = physics.make_world((10.0, 0.0), 0.0, (10.0 + ball_dist, 0.0), P, player_vel=player_vel)
    return w.replace(frozen=jnp.int32(frozen))


def command(w, a, params=P):
    cmd, sent, invalid = _to_command(w, a, params)
    return int(cmd.kind), float(cmd.power), float(cmd.direction), bool(sent), bool(invalid)


# --- flat layout ----------------------------------------------------------

def test_flat_dims():
    assert actions.flat_dim(3) == 8
    assert actions.flat_dim(4) == 10
    for bad in (2, 5, 0):
        with pytest.raises(ValueError, match="n_kinds"):
            actions.flat_dim(bad)


# params block: dash power, dash dir, turn dir, kick power, kick dir[, tackle dir]
PRM3 = [55.0, -30.0, 70.0, 80.0, 12.0]
PRM4 = PRM3 + [-150.0]


@pytest.mark.parametrize("scores,kind,power,direction", [
    ([0.9, 0.1, -0.5], DASH, 55.0, -30.0),
    ([-0.2, 0.3, 0.1], TURN, None, 70.0),
    ([-1.0, -0.9, -0.8], KICK, 80.0, 12.0),
])
def test_from_flat_three_kinds(scores, kind, power, direction):
    a = _from_flat(jnp.asarray(scores + PRM3, jnp.float32), 3)
    assert int(a.kind) == kind
    assert float(a.direction) == pytest.approx(direction)
    if power is not None:
        assert float(a.power) == pytest.approx(power)


@pytest.mark.parametrize("scores,kind,power,direction", [
    ([0.9, 0.1, -0.5, 0.0], DASH, 55.0, -30.0),
    ([-0.2, 0.3, 0.1, 0.2], TURN, None, 70.0),
    ([0.0, 0.1, 0.5, 0.4], KICK, 80.0, 12.0),
    ([0.0, 0.1, 0.5, 0.6], TACKLE, None, -150.0),
])
def test_from_flat_four_kinds(scores, kind, power, direction):
    a = _from_flat(jnp.asarray(scores + PRM4, jnp.float32), 4)
    assert int(a.kind) == kind
    assert float(a.direction) == pytest.approx(direction)
    if power is not None:
        assert float(a.power) == pytest.approx(power)


def test_from_flat_vmaps():
    flat = jnp.asarray([[0.9, 0.1, -0.5] + PRM3, [-1.0, -0.9, -0.8] + PRM3], jnp.float32)
    a = jax.jit(jax.vmap(functools.partial(actions.from_flat, n_kinds=3)))(flat)
    np.testing.assert_array_equal(np.asarray(a.kind), [DASH, KICK])
    np.testing.assert_allclose(np.asarray(a.power), [55.0, 80.0])


def test_bounds_three_kinds():
    lo, hi = actions.bounds(3)
    assert lo.shape == hi.shape == (8,) and lo.dtype == np.float32
    np.testing.assert_array_equal(lo, [-1, -1, -1, 0, -180, -180, 0, -180])
    np.testing.assert_array_equal(hi, [1, 1, 1, 100, 180, 180, 100, 180])


def test_bounds_four_kinds_and_dash_power_min():
    lo, hi = actions.bounds(4, dash_power_min=-100.0)
    assert lo.shape == hi.shape == (10,)
    np.testing.assert_array_equal(lo, [-1, -1, -1, -1, -100, -180, -180, 0, -180, -180])
    np.testing.assert_array_equal(hi, [1, 1, 1, 1, 100, 180, 180, 100, 180, 180])


# --- the agent library's rewrite ------------------------------------------

@pytest.mark.parametrize("power,expected", [(150.0, 100.0), (-20.0, 0.0), (40.0, 40.0),
                                            (100.0, 100.0), (0.0, 0.0)])
def test_kick_power_clamped_to_0_100(power, expected):
    kind, p, d, sent, invalid = command(world(), act(KICK, power, 25.0))
    assert (kind, sent, invalid) == (KICK, True, False)
    assert p == pytest.approx(expected)
    assert d == pytest.approx(25.0)


@pytest.mark.parametrize("vel,moment,expected", [
    ((0.0, 0.0), 30.0, 30.0),  # at rest: unchanged
    ((0.1, 0.0), 30.0, 45.0),  # 30 * (1 + 5 * 0.1)
    ((0.3, 0.4), 20.0, 70.0),  # speed 0.5: 20 * 3.5
    ((0.3, 0.4), -40.0, -140.0),
    ((0.1, 0.0), 150.0, 180.0),  # 225 clamped
    ((0.1, 0.0), -150.0, -180.0),
    ((0.0, 0.0), 179.0, 179.0),
])
def test_turn_moment_premultiplied_and_clamped(vel, moment, expected):
    kind, _, d, sent, invalid = command(world(player_vel=vel), act(TURN, 0.0, moment))
    assert (kind, sent, invalid) == (TURN, True, False)
    assert d == pytest.approx(expected, abs=1e-4)


def test_turn_net_effect_is_the_requested_angle():
    # library rewrite then the server's turn: net = requested (no noise)
    w = world(player_vel=(0.2, 0.0))
    cmd, _, _ = _to_command(w, act(TURN, 0.0, 50.0), P)
    w2, _ = _cycle(U0, w, cmd, P)
    assert float(w2.body) == pytest.approx(50.0, abs=1e-3)
    # saturation: 180 / (1 + 5 * 0.2) = 90
    cmd, _, _ = _to_command(w, act(TURN, 0.0, 170.0), P)
    w2, _ = _cycle(U0, w, cmd, P)
    assert float(w2.body) == pytest.approx(90.0, abs=1e-3)


@pytest.mark.parametrize("dist,kickable", [(1.02, True), (1.05, False), (1.08, False),
                                           (0.5, True)])
def test_kick_not_kickable_by_library_becomes_noop_and_not_sent(dist, kickable):
    kind, _, _, sent, invalid = command(world(ball_dist=dist), act(KICK, 80.0, 0.0))
    assert invalid is False
    assert sent is kickable
    assert kind == (KICK if kickable else NOOP)


def test_kick_at_1_05_m_has_no_effect_in_the_cycle():
    # the server itself would accept it (1.05 <= 1.085); the library does not send it
    w = world(ball_dist=1.05)
    cmd, sent, _ = _to_command(w, act(KICK, 100.0, 0.0), P)
    w2, ev = _cycle(U0, w, cmd, P)
    np.testing.assert_allclose(np.asarray(w2.ball_pos), [11.05, 0.0], atol=1e-6)
    assert not bool(ev.kicked) and not bool(sent)


@pytest.mark.parametrize("a", [act(DASH, 100.0, 0.0), act(TURN, 0.0, 30.0),
                               act(KICK, 50.0, 0.0), act(TACKLE, 0.0, 0.0)])
def test_frozen_player_sends_nothing(a):
    kind, _, _, sent, invalid = command(world(frozen=4), a)
    assert (kind, sent, invalid) == (NOOP, False, False)


def test_frozen_player_sends_nothing_without_the_library_either():
    _, _, _, sent, _ = command(world(frozen=1), act(DASH, 100.0, 0.0), P_RAW)
    assert sent is False


def test_noop_is_not_sent_and_valid():
    kind, _, _, sent, invalid = command(world(), act(NOOP))
    assert (kind, sent, invalid) == (NOOP, False, False)


def test_dash_and_tackle_pass_through():
    assert command(world(), act(DASH, -70.0, 45.0)) == (DASH, -70.0, 45.0, True, False)
    kind, _, d, sent, invalid = command(world(), act(TACKLE, 0.0, -90.0))
    assert (kind, d, sent, invalid) == (TACKLE, -90.0, True, False)


def test_without_the_library_commands_are_raw():
    w = world(player_vel=(0.1, 0.0), ball_dist=1.05)
    kind, p, d, sent, _ = command(w, act(TURN, 0.0, 150.0), P_RAW)
    assert (kind, d, sent) == (TURN, 150.0, True)
    kind, p, d, sent, _ = command(w, act(KICK, -50.0, 10.0), P_RAW)
    assert (kind, p, d, sent) == (KICK, -50.0, 10.0, True)


# --- invalid actions ------------------------------------------------------

@pytest.mark.parametrize("a", [
    act(DASH, NAN, 0.0),
    act(DASH, 50.0, INF),
    act(TURN, 0.0, NAN),
    act(TURN, 0.0, -INF),
    act(KICK, INF, 0.0),
    act(KICK, 50.0, NAN),
    act(TACKLE, 0.0, NAN),
    act(7, 50.0, 0.0),
    act(-1, 50.0, 0.0),
    act(5, 50.0, 0.0),
])
def test_invalid_actions_become_noop_and_are_flagged(a):
    kind, p, d, sent, invalid = command(world(), a)
    assert (kind, sent, invalid) == (NOOP, False, True)
    assert math.isfinite(p) and math.isfinite(d)
    assert not bool(_is_valid(a))


@pytest.mark.parametrize("a,kind", [
    (act(TURN, NAN, 30.0), TURN),  # a turn has no power
    (act(TACKLE, INF, 10.0), TACKLE),
    (act(NOOP, NAN, NAN), NOOP),
])
def test_nan_in_an_unused_parameter_is_valid(a, kind):
    k, p, d, sent, invalid = command(world(), a)
    assert (k, invalid) == (kind, False)
    assert math.isfinite(p) and math.isfinite(d)
    assert bool(_is_valid(a))


def test_nan_scores_in_a_flat_vector_are_invalid():
    flat = jnp.asarray([NAN, 0.2, 0.1] + PRM3, jnp.float32)
    a = _from_flat(flat, 3)
    kind, _, _, sent, invalid = command(world(), a)
    assert (kind, sent, invalid) == (NOOP, False, True)
    flat = jnp.asarray([0.3, 0.2, INF, 0.0] + PRM4, jnp.float32)
    kind, _, _, sent, invalid = command(world(), _from_flat(flat, 4))
    assert (kind, sent, invalid) == (NOOP, False, True)


def test_nan_in_an_unused_flat_parameter_is_valid():
    # DASH chosen; the kick power (unused) is NaN
    flat = jnp.asarray([0.9, 0.1, -0.5, 55.0, -30.0, 70.0, NAN, 12.0], jnp.float32)
    kind, p, d, sent, invalid = command(world(), _from_flat(flat, 3))
    assert (kind, p, d, sent, invalid) == (DASH, 55.0, -30.0, True, False)
    # TURN chosen; the dash parameters are NaN
    flat = jnp.asarray([-0.2, 0.3, 0.1, NAN, NAN, 70.0, 80.0, NAN], jnp.float32)
    kind, _, d, sent, invalid = command(world(), _from_flat(flat, 3))
    assert (kind, d, sent, invalid) == (TURN, 70.0, True, False)
    # and the used one NaN: invalid
    flat = jnp.asarray([0.9, 0.1, -0.5, NAN, -30.0, 70.0, 80.0, 12.0], jnp.float32)
    kind, _, _, sent, invalid = command(world(), _from_flat(flat, 3))
    assert (kind, sent, invalid) == (NOOP, False, True)


@pytest.mark.parametrize("n_kinds", [3, 4])
def test_normalize_inverts_denormalize(n_kinds):
    unit = jax.random.uniform(jax.random.PRNGKey(0), (16, actions.flat_dim(n_kinds)),
                              minval=-1.0, maxval=1.0)
    physical = actions.denormalize(unit, n_kinds, -100.0)
    np.testing.assert_allclose(actions.normalize(physical, n_kinds, -100.0), unit, atol=1e-5)
    lo, hi = actions.bounds(n_kinds)
    np.testing.assert_allclose(actions.normalize(lo, n_kinds), -1.0)
    np.testing.assert_allclose(actions.normalize(hi, n_kinds), 1.0)
