"""The 59 low-level features on hand-built worlds, against HFO_DOMAIN.md's encodings.

Every expected value below is computed by hand from the spec's formulas
("Low-level features, 1v0"), not by running the library.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hfojax.env import features, physics
from hfojax.env.params import make_params

P = make_params(noise=False)
MAX_D = math.hypot(52.5, 68.0)  # 85.91
F = jnp.bool_(False)
T = jnp.bool_(True)


@jax.jit
def _feats(world, collided_ball, collided_post, last_sent, params):
    return features.features(world, collided_ball, collided_post, last_sent, params)


def feats(world, collided_ball=False, collided_post=False, last_sent=False, params=P):
    out = _feats(world, jnp.bool_(collided_ball), jnp.bool_(collided_post),
                 jnp.bool_(last_sent), params)
    return np.asarray(out, np.float64)


def world(player_pos=(10.0, 0.0), body=0.0, ball_pos=(20.0, 5.0), **kw):
    return physics.make_world(player_pos, body, ball_pos, P, **kw)


def prox(d):
    return 2.0 * (1.0 - min(max(d / MAX_D, 0.0), 1.0)) - 1.0


def unorm(v, lo, hi):
    return min(max(2.0 * (v - lo) / (hi - lo) - 1.0, -1.0), 1.0)


# --- shape and range ------------------------------------------------------

WORLDS = [
    world(),
    world((42.5, 0.0), 0.0, (42.8, 0.1)),
    world((0.0, 0.0), 180.0, (0.0, 0.0)),  # ball on the player
    world((-5.0, -39.0), -90.0, (60.0, 40.0), player_vel=(1.0, -1.0), ball_vel=(3.0, 3.0)),
    world((57.5, 39.0), 135.0, (-52.5, -34.0), player_vel=(0.3, 0.2), ball_vel=(-8.0, 0.0)),
    world((52.5, 34.0), 45.0, (52.5, 34.0)),  # ball exactly on a corner landmark
    world((36.0, 20.16), -179.9, (36.0, -20.16), ball_vel=(0.0, -0.01)),
]


@pytest.mark.parametrize("i", range(len(WORLDS)))
def test_all_59_values_finite_and_in_unit_range(i):
    w = WORLDS[i]
    for cb, cp, ls in [(False, False, False), (True, True, True)]:
        f = feats(w, cb, cp, ls)
        assert f.shape == (features.N_FEATURES,) == (59,)
        assert np.all(np.isfinite(f))
        assert np.all(f >= -1.0) and np.all(f <= 1.0)
    assert _feats(w, F, F, F, P).dtype == jnp.float32


def test_valid_flags_are_plus_one():
    f = feats(world())
    for i in (0, 1, 50, 54):
        assert f[i] == 1.0


def test_every_landmark_sin_cos_is_a_unit_vector():
    f = feats(world((17.0, -3.0), 33.0, (20.0, 5.0)))
    for base in list(range(13, 46, 3)) + [51]:
        assert f[base] ** 2 + f[base + 1] ** 2 == pytest.approx(1.0, abs=1e-5)


# --- self features --------------------------------------------------------

@pytest.mark.parametrize("body", [0.0, 30.0, -120.0, 180.0])
def test_at_rest_velocity_angle_is_zero(body):
    f = feats(world(body=body))
    b = math.radians(body)
    # 2-3: sin, cos of (body - 0); 5-6: body's sin, cos
    np.testing.assert_allclose(f[2:4], [math.sin(b), math.cos(b)], atol=1e-6)
    np.testing.assert_allclose(f[5:7], [math.sin(b), math.cos(b)], atol=1e-6)
    assert f[4] == -1.0  # speed 0 -> norm over [0, 0.46] = -1
    # ball at rest: its velocity angle is 0 -> (0, 1)
    np.testing.assert_allclose(f[56:58], [0.0, 1.0], atol=1e-7)
    assert f[55] == -1.0


def test_self_velocity_angle_relative_to_body():
    # body 0, velocity along +y (angle 90): body - vel angle = -90 -> (-1, 0)
    f = feats(world(body=0.0, player_vel=(0.0, 0.2)))
    np.testing.assert_allclose(f[2:4], [-1.0, 0.0], atol=1e-6)
    # body 90, velocity along +x (angle 0): body - vel = 90 -> (1, 0)
    f = feats(world(body=90.0, player_vel=(0.2, 0.0)))
    np.testing.assert_allclose(f[2:4], [1.0, 0.0], atol=1e-6)
    # body 45, velocity at 45: (0, 1)
    f = feats(world(body=45.0, player_vel=(0.1, 0.1)))
    np.testing.assert_allclose(f[2:4], [0.0, 1.0], atol=1e-6)


@pytest.mark.parametrize("vel,expected", [
    ((0.0, 0.2), 2 * 0.2 / 0.46 - 1),
    ((0.23, 0.0), 0.0),
    ((0.3, -0.4), 1.0),  # 0.5 > 0.46: clamped
    ((0.46, 0.0), 1.0),
])
def test_speed_feature_4(vel, expected):
    assert feats(world(player_vel=vel))[4] == pytest.approx(expected, abs=1e-5)


@pytest.mark.parametrize("body", [0.0, 90.0, -90.0, 150.0, -45.0])
def test_body_sin_cos_5_6(body):
    f = feats(world(body=body, player_vel=(0.1, -0.3)))
    b = math.radians(body)
    np.testing.assert_allclose(f[5:7], [math.sin(b), math.cos(b)], atol=1e-6)


@pytest.mark.parametrize("stamina,expected", [(8000.0, 1.0), (4000.0, 0.0), (0.0, -1.0),
                                              (2000.0, -0.5)])
def test_stamina_feature_7(stamina, expected):
    w = world().replace(stamina=jnp.float32(stamina))
    assert feats(w)[7] == pytest.approx(expected, abs=1e-6)


@pytest.mark.parametrize("frozen,expected", [(0, -1.0), (1, 1.0), (9, 1.0), (10, 1.0)])
def test_frozen_flag_8(frozen, expected):
    w = world().replace(frozen=jnp.int32(frozen))
    assert feats(w)[8] == expected


def test_collision_flags_9_11_are_the_given_events_and_no_player_collision():
    w = world()
    f = feats(w, collided_ball=False, collided_post=False)
    assert (f[9], f[10], f[11]) == (-1.0, -1.0, -1.0)
    f = feats(w, collided_ball=True, collided_post=False)
    assert (f[9], f[10], f[11]) == (1.0, -1.0, -1.0)
    f = feats(w, collided_ball=False, collided_post=True)
    assert (f[9], f[10], f[11]) == (-1.0, -1.0, 1.0)


@pytest.mark.parametrize("dist,expected", [(0.5, 1.0), (1.02, 1.0), (1.04, -1.0), (1.085, -1.0),
                                           (3.0, -1.0)])
def test_kickable_12_uses_the_library_test_1_03(dist, expected):
    # the ball along a diagonal, so the distance is not aligned with an axis
    d = dist / math.sqrt(2.0)
    w = world((10.0, 0.0), 0.0, (10.0 + d, d))
    assert feats(w)[12] == expected
    assert bool(features.library_kickable(w, P)) == (expected > 0)


# --- landmarks ------------------------------------------------------------

def test_goal_centre_landmark_straight_ahead():
    f = feats(world((42.5, 0.0), 0.0, (30.0, 0.0)))
    assert f[13] == pytest.approx(0.0, abs=1e-6)
    assert f[14] == pytest.approx(1.0, abs=1e-6)
    assert f[15] == pytest.approx(2 * (1 - 10 / 85.91) - 1, abs=1e-4)
    assert f[15] == pytest.approx(prox(10.0), abs=1e-6)


def test_all_landmarks_from_42_5_0_facing_0():
    f = feats(world((42.5, 0.0), 0.0, (30.0, 0.0)))
    pts = [(52.5, 0.0), (52.5, -7.01), (52.5, 7.01), (36.0, 0.0), (36.0, -20.16), (36.0, 20.16),
           (0.0, 0.0), (0.0, -34.0), (52.5, -34.0), (52.5, 34.0), (0.0, 34.0)]
    for k, (lx, ly) in enumerate(pts):
        dx, dy = lx - 42.5, ly - 0.0
        a = math.atan2(dy, dx)  # body 0
        d = math.hypot(dx, dy)
        np.testing.assert_allclose(f[13 + 3 * k: 16 + 3 * k], [math.sin(a), math.cos(a), prox(d)],
                                   atol=2e-5, err_msg=f"landmark {k}")


def test_landmark_to_the_right_has_positive_sin():
    # body 0: +y is to the player's right (clockwise); post bottom (52.5, +7.01) is right
    f = feats(world((52.5, 0.0), 0.0, (30.0, 0.0)))
    assert f[19] == pytest.approx(1.0, abs=1e-6) and f[20] == pytest.approx(0.0, abs=1e-6)
    assert f[16] == pytest.approx(-1.0, abs=1e-6)  # post top is to the left
    # the goal centre, straight ahead when facing 0, is to the right when facing -90 (up)
    f = feats(world((42.5, 0.0), -90.0, (30.0, 0.0)))
    assert f[13] == pytest.approx(1.0, abs=1e-6) and f[14] == pytest.approx(0.0, abs=1e-6)
    # and behind when facing 180
    f = feats(world((42.5, 0.0), 180.0, (30.0, 0.0)))
    assert f[13] == pytest.approx(0.0, abs=1e-6) and f[14] == pytest.approx(-1.0, abs=1e-6)


def test_landmark_at_the_player_position_is_angle_zero_and_proximity_one():
    # player on the centre spot facing 60: the landmark vector is zero, angle 0
    f = feats(world((0.0, 0.0), 60.0, (10.0, 0.0)))
    b = math.radians(60.0)
    # relative angle = 0 - body
    np.testing.assert_allclose(f[31:34], [math.sin(-b), math.cos(-b), 1.0], atol=1e-6)


# --- lines ----------------------------------------------------------------

@pytest.mark.parametrize("pos", [(42.5, 0.0), (10.0, -20.0), (0.0, 34.0), (-1.0, -35.0),
                                 (55.0, 10.0), (26.25, 0.0)])
def test_line_proximities_46_49(pos):
    x, y = pos
    f = feats(world(pos, 0.0, (20.0, 5.0)))
    expected = [1 - 2 * min(max(d / D, 0.0), 1.0) for d, D in
                [(x, 57.75), (52.5 - x, 57.75), (34 + y, 71.4), (34 - y, 71.4)]]
    np.testing.assert_allclose(f[46:50], expected, atol=1e-5)


def test_line_proximities_hand_values():
    f = feats(world((42.5, 0.0), 0.0, (20.0, 5.0)))
    np.testing.assert_allclose(f[46:50], [1 - 85 / 57.75, 1 - 20 / 57.75, 1 - 68 / 71.4,
                                          1 - 68 / 71.4], atol=1e-5)
    f = feats(world((-1.0, 0.0), 0.0, (20.0, 5.0)))
    assert f[46] == 1.0  # beyond the line x = 0
    f = feats(world((52.5, 34.0), 0.0, (20.0, 5.0)))
    assert f[47] == 1.0 and f[49] == 1.0  # on the lines


# --- ball -----------------------------------------------------------------

def test_ball_features_51_55():
    # player at (10, 0) facing 90 (+y); ball at (10, 5): straight ahead
    f = feats(world((10.0, 0.0), 90.0, (10.0, 5.0)))
    np.testing.assert_allclose(f[51:54], [0.0, 1.0, prox(5.0)], atol=1e-6)
    # ball at (15, 0): angle 0 - 90 = -90: to the left
    f = feats(world((10.0, 0.0), 90.0, (15.0, 0.0)))
    np.testing.assert_allclose(f[51:54], [-1.0, 0.0, prox(5.0)], atol=1e-6)
    # facing 0, ball at (13, 4): d = 5, angle atan2(4, 3)
    f = feats(world((10.0, 0.0), 0.0, (13.0, 4.0)))
    np.testing.assert_allclose(f[51:54], [0.8, 0.6, prox(5.0)], atol=1e-6)
    # proximity clipped at -1 beyond maxD
    f = feats(world((-52.5, -34.0), 0.0, (52.5, 40.0)))
    assert f[53] == -1.0


def test_ball_velocity_features_55_57():
    f = feats(world(ball_vel=(0.3, -0.4)))
    assert f[55] == pytest.approx(unorm(0.5, 0.0, 5.0), abs=1e-6)  # -0.8
    # global angle of (0.3, -0.4): sin -0.8, cos 0.6 (not relative to the body)
    np.testing.assert_allclose(f[56:58], [-0.8, 0.6], atol=1e-6)
    f = feats(world(body=77.0, ball_vel=(-2.5, 0.0)))
    assert f[55] == pytest.approx(0.0, abs=1e-6)
    np.testing.assert_allclose(f[56:58], [0.0, -1.0], atol=1e-6)
    f = feats(world(ball_vel=(6.0, 0.0)))
    assert f[55] == 1.0  # clamped


# --- last action ----------------------------------------------------------

def test_last_action_58():
    w = world()
    assert feats(w, last_sent=True)[58] == 1.0
    assert feats(w, last_sent=False)[58] == -1.0


def test_maxd_parameter_scales_proximities():
    old = make_params(noise=False, feature_max_dist=math.hypot(52.5, 34.0))
    f = feats(world((42.5, 0.0), 0.0, (30.0, 0.0)), params=old)
    assert f[15] == pytest.approx(2 * (1 - 10 / 62.55) - 1, abs=1e-4)


def test_features_vmap_over_worlds():
    ws = jax.tree.map(lambda *xs: jnp.stack(xs), *WORLDS)
    n = len(WORLDS)
    out = jax.jit(jax.vmap(features.features, in_axes=(0, 0, 0, 0, None)))(
        ws, jnp.zeros(n, bool), jnp.zeros(n, bool), jnp.ones(n, bool), P)
    assert out.shape == (n, 59)
    np.testing.assert_allclose(np.asarray(out[0]), feats(WORLDS[0], last_sent=True), atol=1e-6)


@jax.jit
def _random_batch(key):
    n = 2048
    k = jax.random.split(key, 7)
    ws = physics.World(
        player_pos=jax.random.uniform(k[0], (n, 2), minval=-120.0, maxval=120.0),
        player_vel=jax.random.normal(k[1], (n, 2)) * 2.0,
        body=jax.random.uniform(k[2], (n,), minval=-180.0, maxval=180.0),
        stamina=jax.random.uniform(k[3], (n,), minval=0.0, maxval=8000.0),
        effort=jnp.ones(n), recovery=jnp.ones(n), capacity=jnp.full(n, 130600.0),
        frozen=jax.random.randint(k[6], (n,), 0, 11),
        ball_pos=jax.random.uniform(k[4], (n, 2), minval=-120.0, maxval=120.0),
        ball_vel=jax.random.normal(k[5], (n, 2)) * 4.0)
    # a few with the ball exactly on the player and everything at rest
    ws = ws.replace(ball_pos=ws.ball_pos.at[:8].set(ws.player_pos[:8]),
                    player_vel=ws.player_vel.at[:8].set(0.0), ball_vel=ws.ball_vel.at[:8].set(0.0))
    flags = jax.random.bernoulli(k[0], 0.5, (3, n))
    out = jax.vmap(features.features, in_axes=(0, 0, 0, 0, None))(
        ws, flags[0], flags[1], flags[2], P)
    return out, ws.frozen


def test_random_worlds_in_range():
    """2048 random worlds, positions far off the pitch and speeds beyond every cap included."""
    out, frozen = _random_batch(jax.random.PRNGKey(0))
    out = np.asarray(out)
    assert out.shape == (2048, 59)
    assert np.all(np.isfinite(out)) and np.all(np.abs(out) <= 1.0)
    # sin^2 + cos^2 = 1 for every angle feature
    for i in [2, 5, 51, 56] + list(range(13, 46, 3)):
        np.testing.assert_allclose(out[:, i] ** 2 + out[:, i + 1] ** 2, 1.0, atol=1e-5)
    np.testing.assert_array_equal(out[:, 8], np.where(np.asarray(frozen) > 0, 1.0, -1.0))


@pytest.mark.parametrize("turn", [30.0, -100.0])
def test_a_turn_changes_only_the_body_relative_angles_and_the_body_angle(turn):
    # TURNED: BODY_RELATIVE_ANGLES (the pairs a turn rotates) and BODY_ANGLE (Config.novelty_features)
    kw = dict(player_pos=(10.0, -5.0), ball_pos=(20.0, 5.0), player_vel=(0.2, 0.1))
    changed = np.flatnonzero(np.abs(feats(world(body=20.0, **kw))
                                    - feats(world(body=20.0 + turn, **kw))) > 1e-6)
    assert len(features.BODY_RELATIVE_ANGLES) == 26
    np.testing.assert_array_equal(changed, features.TURNED)
