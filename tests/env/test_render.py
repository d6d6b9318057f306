"""hfojax.env.render: a PNG of a state, a GIF of an episode, the monitor's y-flip."""


import jax
import numpy as np
import pytest

pytest.importorskip("matplotlib")
pytest.importorskip("PIL")

from hfojax import HFOEnv, make_params  # noqa: E402
from hfojax.env import physics, referee, scripted  # noqa: E402
from hfojax.env.render import record_episode, render_episode, render_state  # noqa: E402
from tests.policies import two_arg  # noqa: E402

PARAMS = make_params()
ENV = HFOEnv(3)


# the scripted agent's policy as `policy(key, obs)`; one object, so that
# record_episode compiles once for all tests
SCRIPTED = two_arg(scripted.policy)
MAX_STEPS = 120


def test_png_of_a_reset_state(tmp_path):
    _, state = jax.jit(ENV.reset)(jax.random.PRNGKey(0), PARAMS)
    path = tmp_path / "reset.png"
    assert render_state(state, PARAMS, path) is None
    assert path.stat().st_size > 1000
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_world_accepted_and_figure_returned():
    world = physics.make_world([30.0, 5.0], 45.0, [31.0, 5.0], PARAMS)
    fig = render_state(world, PARAMS)
    assert fig.axes and fig.axes[0].get_xlim() == (-2.0, 55.0)


def test_y_axis_flipped_like_the_monitor():
    """+y is down the screen: a player at y = +20 is drawn in the lower half."""
    world = physics.make_world([30.0, 20.0], 90.0, [31.0, 20.0], PARAMS)
    fig = render_state(world, PARAMS)
    ax = fig.axes[0]
    assert ax.yaxis_inverted()
    bottom, top = ax.get_ylim()
    assert bottom == 36.0 and top == -36.0
    fig.canvas.draw()
    _, y_player = ax.transData.transform((30.0, 20.0))
    _, y_low, = ax.transAxes.transform((0.0, 0.5))
    assert y_player < y_low  # display coordinates grow upwards
    # The body line of a body angle of 90 deg (clockwise from +x) points to +y: down.
    heading = [ln for ln in ax.lines if len(ln.get_xdata()) == 2 and ln.get_color() == "black"]
    (x0, x1), (y0, y1) = heading[-1].get_xdata(), heading[-1].get_ydata()
    assert x1 == pytest.approx(x0, abs=1e-9) and y1 > y0


def test_gif_of_a_scripted_episode(tmp_path):
    states, info = record_episode(ENV, SCRIPTED, jax.random.PRNGKey(0), PARAMS,
                                  max_steps=MAX_STEPS, return_info=True)
    n = info["length"] + 1
    assert states.world.player_pos.shape == (n, 2) and states.time.shape == (n,)
    assert int(states.time[0]) == 0 and int(states.time[-1]) == info["length"]
    if info["outcome"] == referee.GOAL:  # the final frame is the ending state, before reset
        assert states.world.ball_pos[-1, 0] > PARAMS.pitch_length / 2.0
    path = tmp_path / "episode.gif"
    frames = render_episode(jax.tree.map(lambda x: x[:30], states), PARAMS, path, fps=10,
                            title="scripted")
    assert frames == min(30, n)
    assert path.read_bytes()[:6] in (b"GIF89a", b"GIF87a") and path.stat().st_size > 1000
    from PIL import Image

    with Image.open(path) as im:
        assert im.n_frames == frames


def test_record_episode_stops_at_the_first_ending():
    """frames_per_trial 10: the episode ends OUT_OF_TIME after 11 steps (12 frames),
    not at the scan's end, and the states after the auto-reset are dropped."""
    params = make_params(frames_per_trial=10)
    states, info = record_episode(ENV, SCRIPTED, jax.random.PRNGKey(1), params,
                                  max_steps=MAX_STEPS, return_info=True)
    assert info["outcome"] == referee.OUT_OF_TIME and info["length"] == 11
    assert states.world.body.shape == (12,)
    np.testing.assert_array_equal(states.time, np.arange(12))


def test_missing_matplotlib_says_how_to_install(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "matplotlib", None)
    world = physics.make_world([30.0, 5.0], 0.0, [31.0, 5.0], PARAMS)
    with pytest.raises(ImportError, match=r"pip install hfojax\[plots\]"):
        render_state(world, PARAMS)
