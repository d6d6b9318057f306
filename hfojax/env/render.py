"""Pictures of HFO states: a PNG of one state, an animated GIF of an episode.

    from hfojax.env.render import record_episode, render_episode, render_rgb, render_state
    render_state(state, params, "state.png")
    frame = render_rgb(state, params)  # (500, 400, 3) uint8
    states = record_episode(env, policy, key, params, max_steps=501)
    render_episode(states, params, "episode.gif", fps=10)

matplotlib (and pillow for GIFs) is an optional dependency
(``pip install hfojax[plots]``); it is imported only inside these functions and
always with the non-interactive Agg canvas (no display, no pyplot state).

Drawing conventions: the HFO half field to scale (x from -2 to 55 m, y from
-36 to 36 m) with the y axis FLIPPED, as the soccer monitor shows it: the
server's +y points down the screen, and a positive (clockwise) body angle turns
towards +y, i.e. downwards. The player is a circle of true radius
`player_size` (with the kickable area dashed around it and a marker on top, so
it stays visible at small sizes) and a line along its body direction; the ball
is a marker (its true 0.085 m radius would be invisible at this scale).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import lru_cache
from typing import Any

import numpy as np

from hfojax.env.params import EnvParams

X_LIM = (-2.0, 55.0)
Y_LIM = (-36.0, 36.0)  # shown flipped: +y at the bottom
GOAL_DEPTH = 2.44
GOAL_AREA_DEPTH, GOAL_AREA_HALF_WIDTH = 5.5, 9.16
CENTRE_CIRCLE_RADIUS = 9.15
PENALTY_SPOT_X = 52.5 - 11.0
BODY_LINE_LENGTH = 3.0  # m, the heading line's length (not to scale with anything)

_GRASS, _GRASS_OUT, _LINE = "#3f8f4a", "#2f6e39", "white"
_PLAYER, _BALL = "#ffd23f", "white"

_MISSING = "hfojax.env.render needs matplotlib and pillow: pip install hfojax[plots]"


def _mpl():
    """Import matplotlib lazily (optional dependency); the Agg canvas only."""
    try:
        import matplotlib
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as err:  # pragma: no cover - depends on the installation
        raise ImportError(_MISSING) from err
    return matplotlib, Figure, FigureCanvasAgg


def new_figure(figsize, dpi):
    _, Figure, FigureCanvasAgg = _mpl()
    fig = Figure(figsize=figsize, dpi=dpi)
    FigureCanvasAgg(fig)  # attaches itself as fig.canvas
    return fig


def _world_of(state):
    """The `physics.World` of an `EnvState`, or the state itself if it is a World."""
    return getattr(state, "world", state)


def _scalar(x):
    return None if x is None else np.asarray(x).item()


# --------------------------------------------------------------------------- field

def draw_field(ax, params: EnvParams) -> None:
    """The HFO half field (static part): grass, lines, boxes, goal, axis limits."""
    from matplotlib import patches

    half_l, half_w = params.pitch_length / 2.0, params.pitch_width / 2.0
    gw = params.goal_width / 2.0
    from hfojax.env.features import PENALTY_BOX_HALF_WIDTH, PENALTY_BOX_X

    ax.set_facecolor(_GRASS_OUT)
    # The HFO playing area (0 <= x <= 52.5, |y| <= 34), brighter than the rest.
    ax.add_patch(patches.Rectangle((0.0, -half_w), half_l, 2 * half_w, facecolor=_GRASS,
                                   edgecolor="none", zorder=0))
    line = dict(color=_LINE, lw=1.0, zorder=1)
    ax.plot([X_LIM[0], half_l], [-half_w, -half_w], **line)  # touch lines
    ax.plot([X_LIM[0], half_l], [half_w, half_w], **line)
    ax.plot([half_l, half_l], [-half_w, half_w], **line)  # goal line
    ax.plot([0.0, 0.0], [-half_w, half_w], **line)  # halfway line
    ax.add_patch(patches.Circle((0.0, 0.0), CENTRE_CIRCLE_RADIUS, fill=False, ec=_LINE, lw=1.0,
                                zorder=1))
    ax.add_patch(patches.Rectangle((PENALTY_BOX_X, -PENALTY_BOX_HALF_WIDTH), half_l - PENALTY_BOX_X,
                                   2 * PENALTY_BOX_HALF_WIDTH, fill=False, ec=_LINE, lw=1.0,
                                   zorder=1))
    ax.add_patch(patches.Rectangle((half_l - GOAL_AREA_DEPTH, -GOAL_AREA_HALF_WIDTH),
                                   GOAL_AREA_DEPTH, 2 * GOAL_AREA_HALF_WIDTH, fill=False, ec=_LINE,
                                   lw=1.0, zorder=1))
    # Penalty arc: the part of the circle about the spot that lies outside the box.
    cut = math.degrees(math.acos((PENALTY_BOX_X - PENALTY_SPOT_X) / CENTRE_CIRCLE_RADIUS))
    ax.add_patch(patches.Arc((PENALTY_SPOT_X, 0.0), 2 * CENTRE_CIRCLE_RADIUS,
                             2 * CENTRE_CIRCLE_RADIUS, theta1=cut, theta2=360.0 - cut, ec=_LINE,
                             lw=1.0, zorder=1))
    ax.plot([0.0, PENALTY_SPOT_X], [0.0, 0.0], ls="none", marker="o", ms=1.5, color=_LINE,
            zorder=1)
    # The goal: posts at y = +-goal_width / 2, 2.44 m deep behind the goal line.
    ax.add_patch(patches.Rectangle((half_l, -gw), GOAL_DEPTH, 2 * gw, facecolor="#dddddd",
                                   edgecolor=_LINE, lw=1.0, hatch="////", zorder=1))
    post_x = half_l - params.goal_post_radius
    post_y = gw + params.goal_post_radius
    for y in (-post_y, post_y):
        ax.add_patch(patches.Circle((post_x, y), params.goal_post_radius, color="black", zorder=2))
    ax.plot([half_l, half_l], [-gw, gw], ls="none", marker="o", ms=2.5, mfc="white", mec="black",
            mew=0.6, zorder=2)

    ax.set_xlim(*X_LIM)
    ax.set_ylim(Y_LIM[1], Y_LIM[0])  # flipped: the server's +y points down the screen
    ax.set_aspect("equal")
    xt, yt = [0.0, PENALTY_BOX_X, half_l], [-half_w, -PENALTY_BOX_HALF_WIDTH, 0.0,
                                            PENALTY_BOX_HALF_WIDTH, half_w]
    ax.set_xticks(xt, labels=[f"{v:g}" for v in xt])
    ax.set_yticks(yt, labels=[f"{v:g}" for v in yt])
    ax.tick_params(labelsize=6, length=2, pad=1)
    ax.text(0.99, 0.005, "x \u2192, +y \u2193 (server)  markers not to scale", transform=ax.transAxes,
            ha="right", va="bottom", fontsize=4.5, color="white", zorder=5)


class _Artists:
    """The moving part of a picture: ball, player and text, updated in place."""

    def __init__(self, ax, params: EnvParams, trail: bool = False):
        from matplotlib import patches

        self.ax = ax
        self.player = patches.Circle((0.0, 0.0), params.player_size, color=_PLAYER, ec="black",
                                     lw=0.4, zorder=4)
        self.kickable = patches.Circle((0.0, 0.0), params.kickable_area, fill=False,
                                       ec=_PLAYER, lw=0.6, ls="--", zorder=3)
        ax.add_patch(self.kickable)
        ax.add_patch(self.player)
        (self.player_marker,) = ax.plot([], [], ls="none", marker="o", ms=6, mfc=_PLAYER,
                                        mec="black", mew=0.6, zorder=4)
        (self.heading,) = ax.plot([], [], color="black", lw=1.2, solid_capstyle="round", zorder=5)
        (self.trail,) = ax.plot([], [], color="white", lw=0.6, alpha=0.6, zorder=3) if trail else (None,)
        (self.ball,) = ax.plot([], [], ls="none", marker="o", ms=4, mfc=_BALL, mec="black",
                               mew=0.6, zorder=6)
        self.text = ax.text(0.01, 0.995, "", transform=ax.transAxes, ha="left", va="top",
                            fontsize=7, color="white", zorder=7, family="monospace")

    def update(self, player_pos, body, ball_pos, label: str, trail_xy=None):
        px, py = float(player_pos[0]), float(player_pos[1])
        self.player.center = (px, py)
        self.kickable.center = (px, py)
        self.player_marker.set_data([px], [py])
        a = math.radians(float(body))  # server angle: 0 = +x, positive towards +y
        self.heading.set_data([px, px + BODY_LINE_LENGTH * math.cos(a)],
                              [py, py + BODY_LINE_LENGTH * math.sin(a)])
        self.ball.set_data([float(ball_pos[0])], [float(ball_pos[1])])
        if self.trail is not None and trail_xy is not None:
            self.trail.set_data(trail_xy[:, 0], trail_xy[:, 1])
        self.text.set_text(label)


def _label(cycle, stamina, extra: str = "") -> str:
    parts = []
    if cycle is not None:
        parts.append(f"cycle {int(cycle)}")
    if stamina is not None:
        parts.append(f"stamina {float(stamina):.0f}")
    if extra:
        parts.append(extra)
    return "  ".join(parts)


# --------------------------------------------------------------------------- API

def render_state(state, params: EnvParams, path=None, ax=None, *, figsize=(4.0, 5.0), dpi=100,
                 title: str | None = None):
    """Draw one `EnvState` (or `physics.World`) of a single episode.

    With `ax` the picture goes onto that axes; otherwise a new figure (Agg
    canvas) is made. Returns the matplotlib Figure when `path` is None; else
    saves it to `path` (format from the suffix, e.g. PNG) and closes it (a
    figure given through `ax` is saved but left open) and returns None.
    """
    world = _world_of(state)
    if np.shape(world.player_pos) != (2,):
        raise ValueError(f"render_state draws one state; player_pos has shape "
                         f"{np.shape(world.player_pos)} (index a batch or use render_episode)")
    own = ax is None
    if own:
        fig = new_figure(figsize, dpi)
        ax = fig.add_axes((0.09, 0.04, 0.89, 0.9 if title else 0.94))
    else:
        _mpl()
        fig = ax.figure
    draw_field(ax, params)
    if title:
        ax.set_title(title, fontsize=8)
    artists = _Artists(ax, params)
    cycle = getattr(state, "time", None)
    artists.update(np.asarray(world.player_pos), _scalar(world.body), np.asarray(world.ball_pos),
                   _label(_scalar(cycle), _scalar(world.stamina)))
    if path is None:
        return fig
    fig.savefig(path)
    if own:
        _close(fig)
    return None


def render_rgb(state, params: EnvParams, *, figsize=(4.0, 5.0), dpi=100) -> np.ndarray:
    """One state drawn as `render_state` draws it, as an RGB array (height, width, 3) of uint8
    (what Gymnasium's `render_mode="rgb_array"` returns)."""
    fig = render_state(state, params, figsize=figsize, dpi=dpi)
    fig.canvas.draw()
    frame = np.array(fig.canvas.buffer_rgba())[..., :3]
    _close(fig)
    return frame


def _close(fig):
    """Release an Agg figure (it is not registered with pyplot, so dropping it suffices)."""
    fig.clear()


def render_episode(states, params: EnvParams, path, fps: int = 10, title: str | None = None, *,
                   figsize=(4.0, 5.0), dpi=60, trail: bool = True) -> int:
    """An animated GIF of a stacked `EnvState`/`World` pytree (leading time axis).

    One figure is drawn once; each frame only moves the ball, the player, its
    heading and the text (cycle, stamina), and a faint trail of the ball so far.
    Written with matplotlib.animation's PillowWriter. Returns the frame count.
    """
    matplotlib, _, _ = _mpl()
    try:
        from matplotlib.animation import PillowWriter
        import PIL  # noqa: F401  (PillowWriter needs it)
    except ImportError as err:  # pragma: no cover
        raise ImportError(_MISSING) from err

    world = _world_of(states)
    player_pos = np.asarray(world.player_pos, np.float64)
    ball_pos = np.asarray(world.ball_pos, np.float64)
    body = np.asarray(world.body, np.float64)
    if player_pos.ndim != 2:
        raise ValueError(f"render_episode needs a leading time axis; player_pos has shape "
                         f"{player_pos.shape}")
    stamina = np.asarray(world.stamina)
    cycles = getattr(states, "time", None)
    cycles = None if cycles is None else np.asarray(cycles)
    n = player_pos.shape[0]

    fig = new_figure(figsize, dpi)
    ax = fig.add_axes((0.09, 0.04, 0.89, 0.9 if title else 0.94))
    draw_field(ax, params)
    if title:
        ax.set_title(title, fontsize=8)
    artists = _Artists(ax, params, trail=trail)
    writer = PillowWriter(fps=fps)
    with writer.saving(fig, str(path), dpi):
        for t in range(n):
            artists.update(player_pos[t], body[t], ball_pos[t],
                           _label(None if cycles is None else cycles[t], stamina[t]),
                           trail_xy=ball_pos[: t + 1])
            writer.grab_frame()
    _close(fig)
    return n


# --------------------------------------------------------------------------- recording

@lru_cache(maxsize=16)
def _recorder(env, policy: Callable, max_steps: int, with_params: bool):
    """A jitted `lax.scan` of `max_steps` single-episode steps (no vmap)."""
    import jax

    @jax.jit
    def run(key, params, policy_params):
        k_reset, k_run = jax.random.split(key)
        obs, state = env.reset(k_reset, params)

        def body(carry, key):
            obs, state = carry
            k_act, k_step = jax.random.split(key)
            flat = policy(policy_params, k_act, obs) if with_params else policy(k_act, obs)
            obs2, nxt, _, terminated, truncated, info = env.step(k_step, state, flat, params)
            return (obs2, nxt), (state, info["final_state"], terminated | truncated,
                                 info["outcome"])

        _, out = jax.lax.scan(body, (obs, state), jax.random.split(k_run, max_steps))
        return out

    return run


_UNSET = object()


def record_episode(env, policy, key, params: EnvParams, max_steps: int | None = None, *,
                   policy_params: Any = _UNSET, return_info: bool = False):
    """Run one episode with `policy(key, obs) -> flat action` and stack its states.

    With `policy_params` (e.g. network weights), the policy is called as
    `policy(policy_params, key, obs)`, `hfojax.env.rollout`'s convention.

    One `jax.jit(lax.scan(env.step))` of `max_steps` steps (default
    `params.frames_per_trial + 1`, the longest possible episode), no vmap; the
    scan records the state BEFORE each step, and the ending state from
    `info["final_state"]` (`step` auto-resets). The result holds the reset
    state, every intermediate state and the final (ending) state: episode
    length + 1 frames, as numpy arrays. If the episode does not end within
    `max_steps`, the `max_steps` + 1 states so far are returned.

    With `return_info`, returns `(states, info)` where info has the `outcome`
    (HFO status code, `hfojax.env.referee`; IN_GAME if unfinished) and `length`.
    """
    import jax

    if max_steps is None:
        max_steps = int(params.frames_per_trial) + 1
    with_params = policy_params is not _UNSET
    run = _recorder(env, policy, int(max_steps), with_params)
    pre, post, done, outcome = jax.device_get(
        run(key, params, policy_params if with_params else None))
    done = np.asarray(done)
    ended = bool(done.any())
    n = int(np.argmax(done)) + 1 if ended else int(max_steps)  # steps taken
    states = jax.tree.map(lambda p, q: np.concatenate([p[:n], q[n - 1: n]]), pre, post)
    if return_info:
        return states, {"outcome": int(outcome[n - 1]) if ended else 0, "length": n}
    return states


def main(argv: Any = None) -> None:
    """Write the docs pictures: `python -m hfojax.env.render [--out docs] [--seed 0]`."""
    import argparse
    import os

    import jax

    from hfojax.env import HFOEnv, OUTCOME_NAMES, make_params, scripted

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--out", default="docs")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    params = make_params()
    env = HFOEnv(scripted.N_KINDS)
    os.makedirs(args.out, exist_ok=True)
    _, state = env.reset(jax.random.PRNGKey(args.seed), params)
    render_state(state, params, os.path.join(args.out, "reset_state.png"), dpi=100,
                 title="HFO 1v0: a reset state")
    states, info = record_episode(env, scripted.policy, jax.random.PRNGKey(args.seed), params,
                                  return_info=True, policy_params=None)
    title = f"scripted agent: {OUTCOME_NAMES[info['outcome']]} after {info['length']} steps"
    render_episode(states, params, os.path.join(args.out, "scripted_agent.gif"), fps=10,
                   title=title)
    print(title)


if __name__ == "__main__":
    main()
