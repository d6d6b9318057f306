"""One frozen `Config` holds every hyperparameter, with its source.

Sources: [P] the paper, [R] the authors' reference code, [H] Hausknecht and
Stone 2016 (parametrised-action DDPG), [F] the prototype's findings (a first
implementation's learner for 2 cores), [Q] chosen here to fit a 2-core CPU.
`docs/ALGORITHM.md` says where [P] and [R] differ.

A Config checks its fields when made (an `InputError` naming the bad one).
The agents and presets are `hfojax.learner.presets`, which builds a config
with `make_config(preset, agent, **overrides)`; `from_dict` reads one back
from a run directory's config.json.

Switches no preset or agent set were removed after commit 88319a0 (`REMOVED`:
each with the value that left it off); check out that commit to reproduce a
run made with one of them on.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

from hfojax.env import features
from hfojax.errors import INT32_MAX, InputError
from hfojax.env.params import REWARD_BINARY, REWARD_HAND_CRAFTED

EPSILON_SCHEDULES = ("paper", "reference", "linear")
NOVELTIES = ("forward", "rnd", "icm")
NOVELTY_FEATURES = tuple(features.NOVELTY_UNSCORED)
LEARNERS = ("p-ddpg", "mp-dqn")
REMOVED_AFTER = "88319a0"
# The fields removed after commit REMOVED_AFTER, each at its default then (which kept it off).
REMOVED = {"scripted_explorer": False, "twin_critics": False, "return_bound": False,
           "predictor_updates": 1, "explorer_choice": "step", "explorer_episodic": True}


@dataclasses.dataclass(frozen=True)
class Config:
    """Every hyperparameter of a run, in groups; each field's source in brackets."""

    preset: str = "quick"
    """The preset it was made from (`presets.PRESETS`): a label."""
    agent: str = "ce-rmr"
    """The agent (`presets.AGENTS`): which of the fields below it sets."""

    # --- the agent: which parts of the learning system it has (`AGENTS`) ---
    curiosity: bool = True
    """[P] Curious Exploration: a predictor and an explorer DDPG paid by its error."""
    rmr: bool = True
    """[P] Return-based Memory Restoration replay (else FIFO)."""
    reward_kind: int = REWARD_BINARY
    """[P] 0: the binary goal reward; 1: the hand-crafted reward [H]."""
    reward_scale: float = 5.0
    """[P] r = reward_scale * I_goal; [R] 1."""

    # --- the environment: the paper's task and rules ---
    n_envs: int = 128
    """[Q] Episodes played in parallel per seed."""
    n_kinds: int = 3
    """[P][R] Discrete actions: DASH, TURN, KICK (4: + TACKLE)."""
    dash_power_min: float = 0.0
    """[P][R] The actor's dash power range starts here (up to 100)."""
    frames_per_trial: int = 500
    """[P] An episode ends after this many cycles."""
    untouched_time: int = 100
    """HFO's default: an episode ends after this many cycles without a touch."""
    noise: bool = True
    """HFO's default: the server's movement, turn and kick noise."""
    terminal_on_timeout: bool = True
    """[R][H] Every episode end is terminal for the critics' targets."""

    # --- the learner: parametrised-action DDPG (Hausknecht and Stone 2016) ---
    learner: str = "p-ddpg"
    """[P][H] 'p-ddpg'; 'mp-dqn': a Q per discrete action (Bester et al. 2019)."""
    hidden: tuple = (1024, 512, 256, 128)
    """[P][H] Hidden layer sizes of the actors and critics."""
    activation: str = "leaky_relu"
    """[P][H] 'leaky_relu' (slope 0.01), 'relu' or 'tanh'."""
    init_std: float = 0.01
    """[P][H] Weights drawn from N(0, init_std); biases zero (0: the default init)."""
    normalized_actions: bool = False
    """[Q] The actor works in [-1, 1] units (`actions.denormalize`)."""
    lr_actor: float = 1e-3
    """[P] The actor's Adam learning rate."""
    lr_critic: float = 1e-3
    """[P] The critic's Adam learning rate."""
    adam_b1: float = 0.95
    """[P] Adam's beta 1; [R] 0.9."""
    adam_b2: float = 0.999
    """Adam's beta 2."""
    clip_norm: float = 10.0
    """[H] Gradient norm clip."""
    tau: float = 1e-3
    """[H] Soft target update rate; [R] 1e-4."""
    gamma: float = 0.99
    """[H] Discount."""
    beta: float = 0.2
    """[H] Share of the Monte Carlo return in the critic's mixed target."""
    batch_size: int = 32
    """[H] Memories per update; [R] 256."""

    # --- curiosity: the predictor and the explorer ---
    novelty: str = "forward"
    """[P] The explorer's pay: 'forward' (the predictor's error), 'rnd' or 'icm'."""
    novelty_features: str = "all"
    """[P] 'all' features count in the error; 'unrotated' / 'unturned' leave out what a
    turn changes (`features.NOVELTY_UNSCORED`)."""
    predictor_hidden: tuple = (1024, 512, 256, 128)
    """[P] Hidden layer sizes of the predictor."""
    predict_delta: bool = True
    """[F] The predictor forecasts s' - s; [P][R] s' (false)."""
    predictor_lr: float = 1e-3
    """[R] The predictor's Adam learning rate."""
    epsilon_schedule: str = "paper"
    """[P] 'paper': epsilon times epsilon_factor per rewarded step; [R] 'reference': minus
    epsilon_decrement; [H] 'linear' over epsilon_anneal_updates."""
    epsilon_start: float = 1.0
    """[R][H] The explorer's share of the steps at the start."""
    epsilon_floor: float = 0.1
    """[R][H] Its share never falls below this."""
    epsilon_factor: float = 0.999
    """[P] 'a constant factor' per rewarded step (the paper gives no value)."""
    epsilon_decrement: float = 1e-3
    """[R] The reference code's step."""
    epsilon_anneal_updates: int = 10_000
    """[H] The linear schedule's length in updates."""
    explorer_random: bool = True
    """[R] The explorer plays a random action with probability max(floor, 1 - rate n)."""
    explorer_random_rate: float = 3e-5
    """[R] That probability's fall per explorer step."""
    explorer_random_floor: float = 0.1
    """[R] Its floor."""
    intrinsic_fresh: bool = False
    """[R] false: the intrinsic reward stored at collection; true: recomputed when sampled."""

    # --- replay ---
    replay_capacity: int = 500_000
    """[H] Memories the ring holds; [R] 1e6."""
    rmr_alpha: float = 1.0
    """[P] RMR forgets an examined memory with probability exp(-rmr_alpha * return)."""

    # --- schedule: each iteration every episode steps once, then the learners update ---
    updates_per_iter: int = 64
    """Update rounds (exploiter, explorer, predictor) per iteration."""
    update_every: int = 1
    """Iterations between update rounds (for ratios below 1 / n_envs)."""
    warmup_iters: int = 1000
    """[R] Iterations of acting before the first update."""
    train_iters: int = 78_125
    """[P] About 50,000 episodes of about 100 steps at 64 episodes in parallel."""
    chunk_iters: int = 2_000
    """Iterations per compiled chunk; metrics, checkpoint and selection after each."""
    eval_episodes: int = 1000
    """[P] Greedy test episodes per round."""
    select_episodes: int = 0
    """[R] Greedy episodes per seed after each chunk that keep the best exploiter; 0: off."""

    # --- extensions: not in the paper (RESULTS.md says what each was for) ---
    advantage_alpha: float = 0.0
    """Advantage learning for the exploiter's critic (Bellemare et al. 2016); 0: off."""
    positive_fraction: float = 0.0
    """This share of the exploiter's batch from memories of episodes that scored (positive
    Monte Carlo return, `replay.sample_positive`); 0: off."""
    positive_tries: int = 1024
    """Uniform draws tried for each such memory."""
    explorer_extrinsic: float = 0.0
    """The explorer is also paid this times the extrinsic reward; 0: off."""

    def __post_init__(self):
        _check(self)  # a bad field is an InputError naming it, however the Config is made

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=1, sort_keys=True)

    @property
    def staging_window(self) -> int:
        """Delay-line length: the longest episode, frames_per_trial + 1 steps (hfojax.env.environment)."""
        return self.frames_per_trial + 1

    @property
    def positive_batch(self) -> int:
        """Memories of the exploiter's batch drawn from positive returns (positive_fraction)."""
        return round(self.positive_fraction * self.batch_size)

    @property
    def update_to_data(self) -> float:
        """Updates per collected transition."""
        return self.updates_per_iter / (self.n_envs * self.update_every)


# Fields only an agent with Curious Exploration reads (the explorer and the predictor).
CURIOSITY_FIELDS = ("predictor_hidden", "predict_delta", "novelty", "novelty_features",
                    "predictor_lr", "explorer_random", "explorer_random_rate",
                    "explorer_random_floor", "intrinsic_fresh", "explorer_extrinsic")


def _is_number(v: Any) -> bool:
    """An int or a float, not a bool (true would pass as 1)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _is_int(v: Any) -> bool:
    """An int, not a bool and not a float (3.0 would pass as 3 and break a shape)."""
    return isinstance(v, int) and not isinstance(v, bool)


def _check(cfg: Config) -> Config:
    def fail(name, allowed):
        raise InputError(f"Config.{name} = {getattr(cfg, name)!r}: {allowed}")

    for name in ("preset", "agent"):
        if not isinstance(getattr(cfg, name), str):
            fail(name, "must be a string")
    for name, allowed in (("novelty", NOVELTIES), ("novelty_features", NOVELTY_FEATURES),
                          ("learner", LEARNERS), ("epsilon_schedule", EPSILON_SCHEDULES)):
        if getattr(cfg, name) not in allowed:
            fail(name, f"must be one of {list(allowed)}")
    if cfg.novelty_features != "all" and cfg.novelty != "forward":
        fail("novelty_features", "must be 'all' unless novelty is 'forward'")
    if not _is_int(cfg.n_kinds) or cfg.n_kinds not in (3, 4):
        fail("n_kinds", "must be 3 or 4")
    if not _is_int(cfg.reward_kind) or cfg.reward_kind not in (REWARD_BINARY, REWARD_HAND_CRAFTED):
        fail("reward_kind", "must be 0 (binary) or 1 (hand-crafted)")
    if cfg.activation not in ("leaky_relu", "relu", "tanh"):
        fail("activation", "must be leaky_relu, relu or tanh")
    # Each integer field's range, which the compiled program's counters and indices hold
    # (int32; a metrics row's episode lengths are int16, a replay ring's indices reach 3x its
    # capacity, and an evaluation sums its goal episodes' lengths in an int32).
    ranges = {"frames_per_trial": (1, 2**15 - 1), "replay_capacity": (1, INT32_MAX // 3)}
    ranges.update({name: (1, INT32_MAX) for name in (
        "n_envs", "batch_size", "update_every", "train_iters", "chunk_iters", "untouched_time",
        "epsilon_anneal_updates", "positive_tries")})
    ranges.update({name: (0, INT32_MAX) for name in ("updates_per_iter", "warmup_iters")})
    for name, (low, high) in ranges.items():
        v = getattr(cfg, name)
        if not _is_int(v) or not low <= v <= high:
            fail(name, f"must be an integer in [{low}, {high}]")
    for name, low in (("eval_episodes", 1), ("select_episodes", 0)):
        v, high = getattr(cfg, name), INT32_MAX // cfg.staging_window
        if not _is_int(v) or not low <= v <= high:
            fail(name, f"must be an integer in [{low}, {high}] (frames_per_trial "
                       f"{cfg.frames_per_trial}: their goal steps are summed in an int32)")
    counted = ((cfg.curiosity and cfg.explorer_random, "n_envs", "the explorer's steps"),
               (cfg.epsilon_schedule == "linear", "updates_per_iter", "the updates"))
    for read, per_iteration, what in counted:
        step = getattr(cfg, per_iteration)
        if read and step * cfg.train_iters > INT32_MAX:
            fail("train_iters", f"must be <= {INT32_MAX // step} with {per_iteration} = {step} "
                                f"({what} are counted in an int32)")
    unit = ("adam_b1", "adam_b2", "gamma", "beta", "epsilon_start", "epsilon_floor",
            "explorer_random_floor")
    for name in unit:
        v = getattr(cfg, name)
        if not _is_number(v) or not 0.0 <= v <= 1.0:
            fail(name, "must be in [0, 1]")
    for name in ("tau", "epsilon_factor"):
        v = getattr(cfg, name)
        if not _is_number(v) or not 0.0 < v <= 1.0:
            fail(name, "must be in (0, 1]")
    positive = ("lr_actor", "lr_critic", "predictor_lr", "clip_norm", "reward_scale")
    for name in positive:
        v = getattr(cfg, name)
        if not _is_number(v) or not (v > 0.0 and math.isfinite(v)):
            fail(name, "must be a finite number > 0")
    for name in ("rmr_alpha", "epsilon_decrement", "explorer_random_rate", "init_std",
                 "dash_power_min"):
        v = getattr(cfg, name)
        if not _is_number(v) or not math.isfinite(v):
            fail(name, "must be a finite number")
    share = cfg.positive_fraction
    if not _is_number(share) or not 0.0 <= share <= 1.0:
        fail("positive_fraction", "must be in [0, 1]")
    if share and cfg.positive_batch < 1:
        fail("positive_fraction", f"must be 0 or give at least one memory of the batch "
                                  f"(batch_size {cfg.batch_size})")
    alpha, w = cfg.advantage_alpha, cfg.explorer_extrinsic
    if not _is_number(alpha) or not 0.0 <= alpha < 1.0:
        fail("advantage_alpha", "must be in [0, 1)")
    if not _is_number(w) or not 0.0 <= w < math.inf:
        fail("explorer_extrinsic", "must be a finite number >= 0")
    if cfg.rmr_alpha < 0:
        fail("rmr_alpha", "must be >= 0")
    if not -100.0 <= cfg.dash_power_min <= 0.0:
        fail("dash_power_min", "must be in [-100, 0]")
    for name in ("hidden", "predictor_hidden"):
        v = getattr(cfg, name)
        if not isinstance(v, tuple) or not v or not all(_is_int(h) and 1 <= h <= INT32_MAX
                                                        for h in v):
            fail(name, f"must be a non-empty tuple of positive integers (each <= {INT32_MAX})")
    if cfg.batch_size > cfg.replay_capacity:
        fail("batch_size", f"must be <= replay_capacity ({cfg.replay_capacity})")
    if cfg.n_envs > cfg.replay_capacity:
        fail("n_envs", f"must be <= replay_capacity ({cfg.replay_capacity})")
    for name in ("curiosity", "rmr", "noise", "terminal_on_timeout", "predict_delta",
                 "normalized_actions", "explorer_random", "intrinsic_fresh"):
        if not isinstance(getattr(cfg, name), bool):
            fail(name, "must be true or false")
    return cfg


FIELDS = {f.name: f for f in dataclasses.fields(Config)}


def build(values: dict[str, Any]) -> Config:
    """The Config of `values` (JSON's lists read as tuples); InputError on a field
    Config lacks."""
    unknown = sorted(set(values) - set(FIELDS))
    if unknown:
        raise InputError(f"unknown Config field(s): {', '.join(unknown)}")
    return Config(**{k: tuple(v) if isinstance(v, list) and k in ("hidden", "predictor_hidden")
                     else v for k, v in values.items()})


def from_dict(values: dict[str, Any]) -> Config:
    """A config from `to_json`'s dict (e.g. a run directory's config.json), validated.

    A field the dict lacks (a run made before the field existed) takes Config's
    default: the defaults keep the behaviour of older runs. A removed field
    (`REMOVED`) at the value that left it off is dropped; at any other value it is
    an InputError, as this code no longer reproduces that run.
    """
    values = dict(values)
    for name, off in REMOVED.items():
        value = values.pop(name, off)
        if type(value) is not type(off) or value != off:
            raise InputError(f"Config.{name} = {value!r}: removed after commit {REMOVED_AFTER} "
                             f"(check out {REMOVED_AFTER} to reproduce this run)")
    return build(values)
