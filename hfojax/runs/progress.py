"""A training's progress after each chunk: its record (`progress_record`) and its line."""

from __future__ import annotations

import numpy as np

from hfojax.learner.config import Config


def progress_record(c: Config, rows, it: int, it0: int, wall: float, total_episodes: int,
                    done_before: int) -> dict:
    """After a chunk: the agent, the iteration of its total, the episodes done (since
    iteration 0, all seeds), the last chunk's goal rate, epsilon, and episodes per second
    and the ETA in seconds (both from this process's `total_episodes` and `wall`);
    `done_before`: the episodes of the metrics rows a resumed run started from."""
    episodes = sum(r["episodes"] for r in rows)
    rate = (it - it0) / max(wall, 1e-9)
    return {"agent": c.agent, "iteration": it, "total": c.train_iters,
            "episodes": done_before + total_episodes,
            "goal_rate": sum(r["goals"] for r in rows) / max(episodes, 1),
            "epsilon": float(np.mean([r["epsilon"] for r in rows])),
            "episodes_per_s": total_episodes / max(wall, 1e-9),
            "eta_s": (c.train_iters - it) / max(rate, 1e-9)}


def progress_line(record: dict) -> str:
    """A progress record as the line the training prints."""
    r = record
    return (f"[{r['agent']}] it {r['iteration']}/{r['total']}  episodes {r['episodes']}  "
            f"goal rate {r['goal_rate']:.3f} (last chunk)  epsilon {r['epsilon']:.3f}  "
            f"{r['episodes_per_s']:.0f} episodes/s  ETA {fmt_time(r['eta_s'])}")


def fmt_time(seconds: float) -> str:
    """`3h07m` from an hour on, `7m05s` below."""
    seconds = int(seconds)
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m" if seconds >= 3600 else \
        f"{seconds // 60}m{seconds % 60:02d}s"
