"""EnvParams: HFO defaults, construction from the golden headers, validation, batching."""

import gzip
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hfojax.env import actions, golden
from hfojax.env.environment import HFOEnv
from hfojax.env.params import (REWARD_BINARY, REWARD_HAND_CRAFTED, EnvParams, from_server_param,
                           make_params, validate)

def header(name):
    """The header of a shipped recording (hfojax/env/recordings), by its file's stem."""
    path = next(p for p in golden.RECORDINGS if Path(p).name.startswith(name.split(".")[0]))
    with gzip.open(path, "rt") as f:
        return json.loads(f.readline())


# --- defaults: HFO_DOMAIN.md "Constants" and "Episodes" -------------------

@pytest.mark.parametrize("field,value", [
    ("ball_size", 0.085), ("ball_decay", 0.94), ("ball_speed_max", 3.0), ("ball_accel_max", 2.7),
    ("ball_rand", 0.05), ("player_size", 0.3), ("player_decay", 0.4),
    ("player_speed_max", 1.05), ("player_accel_max", 1.0), ("player_rand", 0.1),
    ("kick_power_rate", 0.027), ("dash_power_rate", 0.006), ("kickable_margin", 0.7),
    ("kick_rand", 0.1), ("inertia_moment", 5.0), ("min_moment", -180.0), ("max_moment", 180.0),
    ("min_dash_power", -100.0), ("max_dash_power", 100.0), ("dash_angle_step", 45.0),
    ("side_dash_rate", 0.4), ("back_dash_rate", 0.6), ("stamina_max", 8000.0),
    ("stamina_inc_max", 45.0), ("extra_stamina", 50.0), ("effort_init", 1.0),
    ("effort_min", 0.6), ("effort_dec_thr", 0.3), ("effort_dec", 0.005),
    ("effort_inc_thr", 0.6), ("effort_inc", 0.01), ("recover_init", 1.0), ("recover_min", 0.5),
    ("recover_dec_thr", 0.3), ("recover_dec", 0.002), ("tackle_dist", 2.0),
    ("tackle_back_dist", 0.0), ("tackle_width", 1.25), ("tackle_exponent", 6.0),
    ("tackle_cycles", 10), ("tackle_power_rate", 0.027), ("goal_width", 14.02),
    ("pitch_length", 105.0), ("pitch_width", 68.0), ("ball_x_min", 0.0), ("ball_x_max", 0.2),
    ("ball_y_max", 0.8), ("untouched_time", 100), ("frames_per_trial", 500),
    ("reward_kind", REWARD_BINARY), ("reward_scale", 5.0), ("noise", True),
    ("agent_library", True),
])
def test_defaults_are_hfo(field, value):
    p = make_params()
    assert getattr(p, field) == pytest.approx(value)
    assert getattr(EnvParams(), field) == pytest.approx(value)


def test_derived_defaults():
    p = make_params()
    assert p.kickable_area == pytest.approx(1.085)
    assert p.collision_dist == pytest.approx(0.385)
    assert p.kickable_area - p.library_kickable_margin == pytest.approx(1.03)
    assert p.feature_max_dist == pytest.approx(85.91, abs=1e-2)
    assert math.isclose(p.feature_max_dist, math.hypot(52.5, 68.0))


def test_overrides_apply():
    p = make_params(noise=False, reward_scale=1.0, frames_per_trial=1000)
    assert p.noise is False and p.reward_scale == 1.0 and p.frames_per_trial == 1000
    assert p.ball_decay == 0.94


# --- from_server_param ----------------------------------------------------

@pytest.mark.parametrize("name,min_dash,step,back", [
    ("hfo_public.jsonl", -100.0, 45.0, 0.6),
    ("rcss19_public.jsonl", 0.0, 1.0, 0.7),
])
def test_from_server_param_golden_headers(name, min_dash, step, back):
    p = from_server_param(header(name)["server_param"])
    assert p.min_dash_power == min_dash
    assert p.dash_angle_step == step
    assert p.back_dash_rate == pytest.approx(back)
    assert p.noise is False  # recorded with all rand values 0
    assert p.agent_library is False  # raw commands
    # a few shared values, and the fields the header does not have keep HFO's defaults
    assert p.ball_decay == pytest.approx(0.94)
    assert p.kickable_margin == pytest.approx(0.7)
    assert p.min_kick_power == -100.0 and p.max_kick_power == 100.0  # minpower / maxpower
    assert p.min_moment == -180.0 and p.max_moment == 180.0
    assert p.tackle_cycles == 10 and isinstance(p.tackle_cycles, int)
    assert p.untouched_time == 100 and p.reward_scale == 5.0
    # every leaf is a plain Python scalar of the field's default type
    for f, default in vars(EnvParams()).items():
        assert type(getattr(p, f)) is type(default), f


def test_from_server_param_noise_follows_rand_and_overrides_win():
    sp = dict(header("hfo_public.jsonl")["server_param"])
    sp["ball_rand"] = 0.05
    assert from_server_param(sp).noise is True
    p = from_server_param(header("hfo_public.jsonl")["server_param"], noise=True,
                          agent_library=True)
    assert p.noise is True and p.agent_library is True


def test_from_server_param_validates():
    sp = dict(header("hfo_public.jsonl")["server_param"])
    sp["ball_decay"] = 1.5
    with pytest.raises(ValueError, match="ball_decay"):
        from_server_param(sp)


# --- validation -----------------------------------------------------------

@pytest.mark.parametrize("overrides,field", [
    (dict(ball_decay=-0.1), "ball_decay"),
    (dict(player_decay=-1e-3), "player_decay"),
    (dict(player_decay=1.2), "player_decay"),
    (dict(ball_decay=1.0001), "ball_decay"),
    (dict(ball_x_min=0.3, ball_x_max=0.2), "ball_x_min"),
    (dict(ball_x_min=0.2, ball_x_max=0.2), "ball_x_min"),
    (dict(untouched_time=100.5), "untouched_time"),
    (dict(frames_per_trial=20.25), "frames_per_trial"),
    (dict(ball_speed_max=float("nan")), "ball_speed_max"),
    (dict(stamina_capacity=float("nan")), "stamina_capacity"),
    (dict(kick_power_rate=float("inf")), "kick_power_rate"),
    (dict(ball_size=0.0), "ball_size"),
    (dict(reward_kind=4), "reward_kind"),
    (dict(untouched_time=0), "untouched_time"),
])
def test_invalid_values_raise_naming_the_field(overrides, field):
    with pytest.raises(ValueError, match=field):
        make_params(**overrides)


_NUMERIC_FIELDS = [f for f, v in vars(EnvParams()).items() if not isinstance(v, bool)]


@pytest.mark.parametrize("field", _NUMERIC_FIELDS)
def test_nan_in_any_numeric_field_raises_naming_it(field):
    with pytest.raises(ValueError, match=rf"\b{field}\b"):
        make_params(**{field: float("nan")})


def test_unknown_field_raises_naming_it():
    with pytest.raises(ValueError, match="ball_decy"):
        make_params(ball_decy=0.9)


def test_unknown_override_of_from_server_param_raises_naming_it():
    with pytest.raises(ValueError, match="not_a_field"):
        from_server_param(header("hfo_public.jsonl")["server_param"], not_a_field=1)


def test_boundary_values_are_allowed():
    make_params(ball_decay=0.0, player_decay=1.0, ball_x_min=-1.0, ball_x_max=1.0,
                untouched_time=1, reward_kind=REWARD_HAND_CRAFTED, stamina_capacity=-1.0,
                min_dash_power=0.0, dash_angle_step=1.0)


def test_validate_checks_every_element_of_a_batch():
    good = make_params()
    batch = jax.tree.map(lambda *x: np.stack([np.asarray(v) for v in x]), good,
                         EnvParams(ball_decay=1.5))
    with pytest.raises(ValueError, match="ball_decay"):
        validate(batch)
    ok = jax.tree.map(lambda *x: np.stack([np.asarray(v) for v in x]), good, good)
    validate(ok)


# --- a batch of parameter sets through vmap -------------------------------

def test_vmapped_step_over_a_batch_of_params():
    env = HFOEnv()
    plist = [make_params(noise=False, reward_scale=5.0),
             make_params(noise=True, reward_scale=1.0, min_dash_power=0.0, dash_angle_step=1.0,
                         back_dash_rate=0.7, agent_library=False, frames_per_trial=20)]
    n = len(plist)
    params = jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *plist)
    # the same hand-built start for both: player at (20, 0) facing 0, ball far away
    state = _batched_state(n)
    keys = jax.random.split(jax.random.PRNGKey(0), n)
    # both play DASH(-100, 0): the HFO server moves back, rcssserver 19 does nothing
    act = actions.Action(kind=jnp.full((n,), actions.DASH, jnp.int32),
                         power=jnp.full((n,), -100.0), direction=jnp.zeros(n))
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, 0)))
    obs, state2, reward, term, trunc, info = step(keys, state, act, params)
    assert obs.shape == (n, 59) and reward.shape == (n,) and term.shape == (n,)
    assert not np.any(np.asarray(term | trunc))
    # HFO: edp = |1 * -100 * 1 * 0.006| = 0.6, backwards (dir 0 + 180), no noise
    np.testing.assert_allclose(np.asarray(state2.world.player_pos[0]), [19.4, 0.0], atol=1e-5)
    # stamina: 8000 - 200 (a back dash costs twice), then + 45
    assert float(state2.world.stamina[0]) == pytest.approx(7845.0)
    # rcssserver 19: min_dash_power 0 clamps the power to 0: no movement (noise of a
    # zero velocity is zero) and no stamina spent
    np.testing.assert_allclose(np.asarray(state2.world.player_pos[1]), [20.0, 0.0], atol=1e-6)
    assert float(state2.world.stamina[1]) == pytest.approx(8000.0)
    np.testing.assert_array_equal(np.asarray(info["invalid_action"]), [0, 0])
    # the library was on for the first only; a back dash is sent either way
    np.testing.assert_array_equal(np.asarray(obs[:, 58]), [1.0, 1.0])


def _batched_state(n):
    from hfojax.env import physics
    from hfojax.env.environment import EnvState
    p = make_params(noise=False)
    w = physics.make_world((20.0, 0.0), 0.0, (5.0, 20.0), p)
    f = jnp.bool_(False)
    one = EnvState(world=w, time=jnp.int32(3), untouched=jnp.int32(3), last_sent=f,
                   collided_ball=f, collided_post=f, touched=f, kick_rewarded=f,
                   episode_return=jnp.float32(0.0))
    return jax.tree.map(lambda x: jnp.stack([x] * n), one)
