"""Each physics rule against a hand-computed case from HFO_DOMAIN.md's formulas."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from hfojax.env import physics
from hfojax.env.params import make_params

P = make_params(noise=False)
U0 = jnp.zeros(physics.N_DRAWS)


def world(**kw):
    base = dict(player_pos=[0.0, 0.0], body=0.0, ball_pos=[20.0, 20.0])
    vel = {k: kw.pop(k) for k in ("player_vel", "ball_vel") if k in kw}
    base.update(kw)
    return physics.make_world(base["player_pos"], base["body"], base["ball_pos"], P, **vel)


def cmd(kind, power=0.0, direction=0.0):
    return physics.Command(kind=jnp.int32(kind), power=jnp.float32(power),
                           direction=jnp.float32(direction))


def test_dash_forward_accel_and_decay():
    w, _ = physics.cycle(U0, world(), cmd(physics.DASH, 100.0, 0.0), P)
    # edp = 1 * 100 * 1 * 0.006 = 0.6; pos += 0.6; vel = 0.6 * 0.4
    np.testing.assert_allclose(w.player_pos, [0.6, 0.0], atol=1e-6)
    np.testing.assert_allclose(w.player_vel, [0.24, 0.0], atol=1e-6)
    # stamina: 8000 - 100, then + min(45, 100)
    assert float(w.stamina) == pytest.approx(7945.0)


def test_dash_direction_rates_and_angle_step():
    # dir 60 rounds to 45 (step 45): rate 0.4 + 0.6 * (1 - 45/90) = 0.7
    w, _ = physics.cycle(U0, world(), cmd(physics.DASH, 100.0, 60.0), P)
    v = 0.6 * 0.7
    np.testing.assert_allclose(w.player_pos, [v * math.cos(math.pi / 4), v * math.sin(math.pi / 4)],
                               atol=1e-6)
    # dir 135 (back half): 0.6 - 0.2 * (1 - 45/90) = 0.5
    w, _ = physics.cycle(U0, world(), cmd(physics.DASH, 100.0, 135.0), P)
    np.testing.assert_allclose(np.linalg.norm(w.player_pos), 0.6 * 0.5, atol=1e-6)


def test_negative_dash_goes_backwards_at_double_cost():
    w, _ = physics.cycle(U0, world(body=90.0), cmd(physics.DASH, -50.0, 0.0), P)
    # power -50, dir 0 -> rate 1, edp 0.3, direction 0 + 180 from body 90 -> -y
    np.testing.assert_allclose(w.player_pos, [0.0, -0.3], atol=1e-6)
    assert float(w.stamina) == pytest.approx(8000.0 - 100.0 + 45.0)
    p19 = make_params(noise=False, min_dash_power=0.0)
    w, _ = physics.cycle(U0, world(), cmd(physics.DASH, -50.0, 0.0), p19)
    np.testing.assert_allclose(w.player_pos, [0.0, 0.0], atol=1e-7)


def test_dash_is_cut_by_stamina():
    w0 = world().replace(stamina=jnp.float32(20.0))
    w, _ = physics.cycle(U0, w0, cmd(physics.DASH, 100.0, 0.0), P)
    # need = min(100, 20 + 50) = 70 -> edp 0.42
    np.testing.assert_allclose(w.player_pos, [0.42, 0.0], atol=1e-6)


def test_turn_inertia():
    w0 = world(player_vel=[0.5, 0.0])
    w, _ = physics.cycle(U0, w0, cmd(physics.TURN, 0.0, 90.0), P)
    assert float(w.body) == pytest.approx(90.0 / (1 + 5 * 0.5), abs=1e-4)
    w, _ = physics.cycle(U0, world(), cmd(physics.TURN, 0.0, 270.0), P)
    assert float(w.body) == pytest.approx(180.0)  # clamped to the max moment


def test_kick_effective_power():
    # ball 0.7 m ahead at 0 deg: dist_ball = 0.7 - 0.385 = 0.315
    w0 = world(ball_pos=[0.7, 0.0])
    w, ev = physics.cycle(U0, w0, cmd(physics.KICK, 100.0, 0.0), P)
    eff = 100 * 0.027 * (1 - 0.25 * 0.315 / 0.7)
    np.testing.assert_allclose(w.ball_pos, [0.7 + min(eff, 2.7), 0.0], atol=1e-5)
    assert bool(ev.kicked)
    far = world(ball_pos=[1.2, 0.0])
    w, ev = physics.cycle(U0, far, cmd(physics.KICK, 100.0, 0.0), P)
    np.testing.assert_allclose(w.ball_pos, [1.2, 0.0])
    assert not bool(ev.kicked)


def test_tackle_probability_power_and_freeze():
    w0 = world(ball_pos=[1.0, 0.0])
    p_fail, _, _ = physics.tackle_fail_probability(w0, P)
    assert float(p_fail) == pytest.approx((1.0 / 2.0) ** 6)
    u = U0.at[physics.U_TACKLE].set(1.0)
    w, ev = physics.cycle(u, w0, cmd(physics.TACKLE, 0.0, 0.0), P)
    assert bool(ev.kicked)
    # eff = 100 * 1 * 0.027 * (1 - 0) = 2.7, ball from rest
    np.testing.assert_allclose(w.ball_pos, [3.7, 0.0], atol=1e-5)
    assert int(w.frozen) == 9
    w2, ev2 = physics.cycle(U0, w, cmd(physics.DASH, 100.0, 0.0), P)
    assert not bool(ev2.accepted)  # frozen: the dash has no effect
    np.testing.assert_allclose(w2.player_pos, w.player_pos)
    behind = world(ball_pos=[-1.0, 0.0])
    _, ev = physics.cycle(u, behind, cmd(physics.TACKLE, 0.0, 0.0), P)
    assert not bool(ev.kicked)


def test_speed_cap_only_with_acceleration():
    w0 = world(ball_vel=[3.5, 0.0])
    w, _ = physics.cycle(U0, w0, cmd(physics.NOOP), P)
    np.testing.assert_allclose(w.ball_vel, [3.5 * 0.94, 0.0], atol=1e-5)
    w0 = world(ball_pos=[0.7, 0.0], ball_vel=[2.5, 0.0])
    w, _ = physics.cycle(U0, w0, cmd(physics.KICK, 100.0, 0.0), P)
    np.testing.assert_allclose(w.ball_vel, [3.0 * 0.94, 0.0], atol=1e-5)


def test_ball_player_collision():
    w0 = world(ball_pos=[0.2, 0.0], player_vel=[0.1, 0.0])
    w, ev = physics.cycle(U0, w0, cmd(physics.NOOP), P)
    assert bool(ev.collided_ball)
    assert float(np.linalg.norm(w.ball_pos - w.player_pos)) == pytest.approx(0.385, abs=1e-4)
    np.testing.assert_allclose(w.player_vel, [-0.1 * 0.1 * 0.4, 0.0], atol=1e-6)


def test_goal_post_reflects_ball():
    # ball rolling in +y straight at the post centre (52.44, 7.07)
    w0 = world(ball_pos=[52.44, 6.0], ball_vel=[0.0, 1.5])
    w, ev = physics.cycle(U0, w0, cmd(physics.NOOP), P)
    assert bool(ev.collided_post)
    assert float(w.ball_vel[1]) < 0.0
    assert float(w.ball_pos[1]) < 7.07 - 0.145


def test_player_kept_within_pitch_margin():
    w0 = world(player_pos=[57.4, 0.0], player_vel=[0.5, 0.0], body=0.0)
    w, _ = physics.cycle(U0, w0, cmd(physics.DASH, 100.0, 0.0), P)
    assert float(w.player_pos[0]) == pytest.approx(57.5)


def test_stamina_effort_recovery():
    w0 = world().replace(stamina=jnp.float32(2000.0))
    w = physics.update_stamina(w0, P)
    assert float(w.recovery) == pytest.approx(1.0 - 0.002)
    assert float(w.effort) == pytest.approx(1.0 - 0.005)
    assert float(w.stamina) == pytest.approx(2000.0 + 0.998 * 45)
    w0 = world().replace(stamina=jnp.float32(6000.0), effort=jnp.float32(0.8))
    w = physics.update_stamina(w0, P)
    assert float(w.effort) == pytest.approx(0.81)


def test_noise_moves_only_when_on():
    noisy = make_params(noise=True)
    w0 = world(player_vel=[0.5, 0.0])
    u = jnp.full(physics.N_DRAWS, 0.9)
    a, _ = physics.cycle(u, w0, cmd(physics.NOOP), P)
    b, _ = physics.cycle(u, w0, cmd(physics.NOOP), noisy)
    assert not np.allclose(a.player_pos, b.player_pos)
    # |noise| <= player_rand * |vel|
    assert np.linalg.norm(np.asarray(b.player_pos) - np.asarray(a.player_pos)) <= 0.1 * 0.5 + 1e-6
