"""One frozen `Config` holds every hyperparameter, with its source.

Sources: [P] the paper, [R] the authors' reference code, [H] Hausknecht and
Stone 2016 (parametrised-action DDPG), [F] the prototype's findings (a first
implementation's learner for 2 cores), [Q] chosen here to fit a 2-core CPU.
`docs/ALGORITHM.md` says where [P] and [R] differ.

Agents are configs, not code paths (`AGENTS`): DDPG, DDPG + CE, DDPG + CE +
RMR, and DDPG with the hand-crafted reward differ only in fields. Presets
(`PRESETS`): `paper` (the paper's text), `reference` (the authors' code),
`quick` (the mechanism in an hour on 2 cores) and `long` (the paper's result
in an afternoon), all on the same task and rules. Build one with
`make_config(preset, agent, **overrides)`; it is validated.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

from hfojax import features
from hfojax.errors import InputError
from hfojax.params import REWARD_BINARY, REWARD_HAND_CRAFTED

EPSILON_SCHEDULES = ("paper", "reference", "linear")
NOVELTIES = ("forward", "rnd", "icm")
NOVELTY_FEATURES = tuple(features.NOVELTY_UNSCORED)
LEARNERS = ("p-ddpg", "mp-dqn")
EXPLORER_CHOICES = ("step", "episode")
NETWORKS = ("exploiter", "explorer", "predictor")  # train.TrainState's learners
# a DDPG learner's half's parts, as ddpg.AgentState's fields: its weights, target, Adam state
PARTS = {"params": "{}_params", "target": "target_{}_params", "opt": "{}_opt_state"}
# the learners, the DDPG learners' halves (each with all its parts) and the parts alone
SWAPPABLE = NETWORKS + tuple(f"{learner}.{half}{part}" for learner in ("exploiter", "explorer")
                             for half in ("actor", "critic")
                             for part in ("", *(f".{p}" for p in PARTS)))


@dataclasses.dataclass(frozen=True)
class Config:
    preset: str = "quick"
    agent: str = "ce-rmr"
    # --- agent (AGENTS) ---
    curiosity: bool = True  # [P] Curious Exploration: predictor + explorer
    rmr: bool = True  # [P] Return-based Memory Restoration replay
    # Not in the paper, a diagnosis: without curiosity, the explorer's share of the steps
    # (epsilon) plays the scripted agent (hfojax.scripted) instead of uniform random actions
    scripted_explorer: bool = False
    reward_kind: int = REWARD_BINARY  # [P] binary; hand-crafted: [H]
    reward_scale: float = 5.0  # [P] r = 5 I_goal; [R] 1
    epsilon_schedule: str = "paper"  # [P] x factor per rewarded step; [R] -0.001; [H] linear
    # --- environment: the paper's task and rules ---
    n_envs: int = 128  # parallel episodes per seed [Q]
    n_kinds: int = 3  # [P][R] DASH, TURN, KICK
    dash_power_min: float = 0.0  # [P][R] dash power in [0, 100]
    frames_per_trial: int = 500  # [P]
    untouched_time: int = 100  # HFO default
    noise: bool = True  # HFO default
    terminal_on_timeout: bool = True  # [R][H] every episode end is terminal
    normalized_actions: bool = False  # [Q] actor works in [-1, 1] units (actions.denormalize)
    # --- networks ---
    hidden: tuple = (1024, 512, 256, 128)  # [P][H]
    activation: str = "leaky_relu"  # [P][H] slope 0.01
    init_std: float = 0.01  # [P][H] N(0, 0.01) weights, zero biases
    predictor_hidden: tuple = (1024, 512, 256, 128)  # [P] (same MLP shape)
    predict_delta: bool = True  # [F] s' - s; [P][R] s', which takes off sooner here (RESULTS.md)
    # [P] forward model P(s, a); "rnd": Burda et al. 2018; "icm": Pathak et al. 2017 (ALGORITHM.md)
    novelty: str = "forward"
    # [P] "all": the forward model's error counts every feature. Not in the paper:
    # "unrotated" skips the 26 body-relative angle features, which a turn rotates all at
    # once (features.BODY_RELATIVE_ANGLES); "unturned" also the body angle, so every
    # feature a turn changes (features.TURNED; RESULTS.md, "What was tried")
    novelty_features: str = "all"
    # --- DDPG ---
    # [P][H] parametrised-action DDPG; "mp-dqn": not in the paper, a Q per discrete action
    # (Bester et al. 2019, Multi-Pass DQN), the kind picked by the critic (hfojax.ddpg)
    learner: str = "p-ddpg"
    lr_actor: float = 1e-3  # [P]
    lr_critic: float = 1e-3  # [P]
    adam_b1: float = 0.95  # [P]; [R] torch default 0.9
    adam_b2: float = 0.999
    clip_norm: float = 10.0  # [H]
    tau: float = 1e-3  # [H]; [R] 1e-4
    gamma: float = 0.99  # [H]
    beta: float = 0.2  # [H] mixed MC / TD target
    # Not in the paper: clipped double Q (Fujimoto et al. 2018, TD3) for both DDPGs, against
    # the critic's overestimation; it made neither learner steady (RESULTS.md, "Which
    # learner settings help")
    twin_critics: bool = False
    # Not in the paper: advantage learning for the exploiter's critic (Bellemare et al. 2016),
    # y - alpha (Q'(s, mu'(s)) - Q'(s, a)), to widen its action gap; 0: off (hfojax.ddpg)
    advantage_alpha: float = 0.0
    # Not in the paper: the exploiter's critic target is at least a memory's return where it
    # scored, y = max(y, R) for R > 0 (lower-bound Q: He et al. 2017; Oh et al. 2018), so one
    # goal episode's value reaches its first step at once (hfojax.ddpg); false: off
    return_bound: bool = False
    # Not in the paper: this share of the exploiter's batch is drawn from the memories with a
    # positive Monte Carlo return (with the binary reward: of episodes that scored), so a few
    # goals weigh in every update; each such memory is the first of `positive_tries` uniform
    # draws that has one, else the uniform draw stays (hfojax.replay.sample_positive); the
    # exploiter's losses and q in metrics.csv are then those of the mixed batch; 0: off
    positive_fraction: float = 0.0
    positive_tries: int = 1024
    predictor_lr: float = 1e-3  # [R]
    # Not in the paper: predictor Adam steps per update round, the first on the DDPGs' batch,
    # each other on a batch of its own (hfojax.train), for the predictor to learn the turn's
    # rotation sooner; 8 did not take the explorer off sooner (RESULTS.md, "What was tried")
    predictor_updates: int = 1
    batch_size: int = 32  # [H]; [R] 256
    replay_capacity: int = 500_000  # [H]; [R] 1e6
    rmr_alpha: float = 1.0  # [P] f = exp(-alpha * return)
    # --- schedule of one training iteration: every env steps once, then updates ---
    updates_per_iter: int = 64  # updates (exploiter, explorer, predictor) per iteration
    update_every: int = 1  # iterations between update rounds (for ratios below 1 / n_envs)
    warmup_iters: int = 1000  # [R] 1000 steps of explorer-only acting, no training
    # --- exploration ---
    epsilon_start: float = 1.0  # [R][H]
    epsilon_floor: float = 0.1  # [R][H]
    epsilon_factor: float = 0.999  # [P] "a constant factor" (value not given)
    epsilon_decrement: float = 1e-3  # [R]
    epsilon_anneal_updates: int = 10_000  # [H] 1.0 -> 0.1 over 10,000 updates
    explorer_random: bool = True  # [R] explorer plays random with prob max(0.1, 1 - 3e-5 n)
    explorer_random_rate: float = 3e-5  # [R]
    explorer_random_floor: float = 0.1  # [R]
    intrinsic_fresh: bool = False  # [R] stored at collection; True: recomputed when sampled
    # [P][R] every episode end stops the intrinsic return. False: non-episodic, as Burda et al.
    # 2018 (RND, sec. 2.3) argue: the explorer bootstraps through episode ends (pure TD, beta 0)
    explorer_episodic: bool = True
    # Not in the paper: the explorer is also paid w times the extrinsic reward, r_int + w r
    # (and R_int + w R), so that a goal, which ends its stream of curiosity, can pay; 0: off
    explorer_extrinsic: float = 0.0
    # [P] who acts is drawn per step: the explorer with probability epsilon. "episode": not in
    # the paper, drawn once per episode at its start, so each episode is one agent's whole
    explorer_choice: str = "step"
    # --- run length and evaluation ---
    train_iters: int = 78_125  # [P] ~50,000 episodes of ~100 steps at 64 envs
    chunk_iters: int = 2_000  # iterations per compiled chunk (host writes metrics between)
    eval_episodes: int = 1000  # [P] 1000 test episodes
    # [R] after every chunk, greedy episodes per seed that pick the exploiter kept as the
    # best (the reference code: 200 every 500 episodes); 0: off, only the last is kept
    select_episodes: int = 0

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=1, sort_keys=True)

    @property
    def staging_window(self) -> int:
        """Delay-line length: the longest episode, frames_per_trial + 1 steps (hfojax.env)."""
        return self.frames_per_trial + 1

    @property
    def positive_batch(self) -> int:
        """Memories of the exploiter's batch drawn from positive returns (positive_fraction)."""
        return round(self.positive_fraction * self.batch_size)

    @property
    def update_to_data(self) -> float:
        """Updates per collected transition."""
        return self.updates_per_iter / (self.n_envs * self.update_every)


AGENTS: dict[str, dict[str, Any]] = {
    "ddpg": dict(curiosity=False, rmr=False, reward_kind=REWARD_BINARY,
                 epsilon_schedule="linear"),
    "ce": dict(curiosity=True, rmr=False, reward_kind=REWARD_BINARY),
    "ce-rmr": dict(curiosity=True, rmr=True, reward_kind=REWARD_BINARY),
    # Not in the paper: CE + RMR with RND's novelty of the next state (its future work).
    "ce-rnd-rmr": dict(curiosity=True, rmr=True, reward_kind=REWARD_BINARY, novelty="rnd",
                       novelty_features="all"),
    "ddpg-shaped": dict(curiosity=False, rmr=False, reward_kind=REWARD_HAND_CRAFTED,
                        epsilon_schedule="linear"),
    # Not in the paper: binary-reward DDPG whose explorer is the scripted agent, epsilon
    # annealed per goal as CE's: can the exploiter learn from goals it is shown?
    "ddpg-scripted": dict(curiosity=False, rmr=False, reward_kind=REWARD_BINARY,
                          scripted_explorer=True, epsilon_schedule="paper"),
}

PRESETS: dict[str, dict[str, Any]] = {
    # The paper's text: its networks and settings; 64 parallel episodes so a GPU is busy.
    "paper": dict(n_envs=64, updates_per_iter=64, epsilon_schedule="paper", predict_delta=False),
    # The authors' code: one episode at a time, 0.1 updates per step, batch 256, and the
    # best of 200 greedy episodes after every chunk of 50,000 steps (about 500 episodes).
    "reference": dict(
        n_envs=1, updates_per_iter=1, update_every=10, batch_size=256, replay_capacity=1_000_000,
        tau=1e-4, adam_b1=0.9, reward_scale=1.0, epsilon_schedule="reference",
        train_iters=5_000_000, chunk_iters=50_000, select_episodes=200, predict_delta=False),
    # 2 cores in an hour: the mechanism, plain DDPG never scoring where CE's explorer does.
    # The prototype's learner [F] (128 episodes in parallel, 4 updates of batch 128 per
    # iteration), 128-128 networks, the curiosity error over what a turn does not change;
    # the selection of the reference code (200 greedy episodes after every chunk).
    "quick": dict(
        n_envs=128, normalized_actions=True, hidden=(128, 128), predictor_hidden=(128, 128),
        init_std=0.0, lr_actor=1e-4, lr_critic=1e-3, tau=5e-3, batch_size=128,
        replay_capacity=500_000, updates_per_iter=4, warmup_iters=600, epsilon_schedule="paper",
        epsilon_factor=0.995, explorer_random_rate=1e-4, novelty_features="unturned",
        train_iters=20_000, chunk_iters=1_000, eval_episodes=1000, select_episodes=200),
}
# 2 cores in an afternoon: the paper's result, `quick` with the exploiter that learns from
# the explorer's goals (a Q per kind, advantage learning, the s' target, the explorer paid
# for goals, a quarter of each batch from goal episodes), twice as long.
PRESETS["long"] = {**PRESETS["quick"], **dict(
    learner="mp-dqn", advantage_alpha=0.9, explorer_extrinsic=10.0, predict_delta=False,
    positive_fraction=0.25, train_iters=40_000)}

# Why each preset's field departs from the paper (`departures`), with the section of
# RESULTS.md that measured it.
DEPARTURE_REASONS = {
    "n_envs": "the prototype's learner for 2 cores ([F]): 128 episodes in parallel",
    "updates_per_iter": "1 update per 32 transitions ([F]); 1 per 256 learnt nothing "
                        "(RESULTS.md, \"Why this preset: the update-to-data ratio\")",
    "batch_size": "the prototype's learner ([F])",
    "normalized_actions": "the actor works in [-1, 1] units, its critic's inputs of one scale",
    "hidden": "learns as the prototype's 256-256 did at a third of the cost "
              "(RESULTS.md, \"The networks: 128-128\")",
    "predictor_hidden": "keeps the curiosity's cost down ([Q])",
    "init_std": "the prototype's learner ([F])",
    "lr_actor": "the prototype's learner ([F])",
    "tau": "the prototype's learner ([F])",
    "warmup_iters": "600 iterations of 128 episodes, where the reference code waits 1,000 steps",
    "epsilon_factor": "the paper names no value; 0.995 per goal ([Q])",
    "explorer_random_rate": "the explorer's random share falls in the shorter run ([Q])",
    "novelty_features": "with all features no explorer scores within the preset: a turn pays "
                        "the explorer most (RESULTS.md, \"Why Curious Exploration does not "
                        "take off on all features\"); the paper's: --set novelty_features=all",
    "train_iters": "sized to the preset's time on 2 cores (RESULTS.md, \"The studies\")",
    "predict_delta": "the prototype's target s' - s ([F]), with which all 5 `quick` explorers "
                     "scored within 20,000 iterations on the unturned features; the paper's s' "
                     "in `long`",
    "chunk_iters": "metrics, checkpoints and the selection every 1,000 iterations",
    "select_episodes": "the reference code's selection of the best exploiter",
    "learner": "a Q per kind (MP-DQN): the explorer takes off sooner (RESULTS.md, \"What the "
               "exploiter needs to learn from goals\")",
    "advantage_alpha": "advantage learning: the exploiter learns from the goals it is shown "
                       "(RESULTS.md, \"What the exploiter needs to learn from goals\")",
    "explorer_extrinsic": "a goal, which ends the explorer's stream of curiosity, pays it "
                          "(RESULTS.md, \"What the exploiter needs to learn from goals\")",
    "positive_fraction": "goals in every exploiter batch: 4 of 4 seeds learnt by 40,000 "
                         "iterations where 1 of 4 did without (RESULTS.md, \"What the "
                         "exploiter needs to learn from goals\")",
}


# Fields only an agent with Curious Exploration reads (the explorer and the predictor).
CURIOSITY_FIELDS = ("predictor_hidden", "predict_delta", "novelty", "novelty_features",
                    "predictor_lr", "predictor_updates", "explorer_random", "explorer_random_rate",
                    "explorer_random_floor", "intrinsic_fresh", "explorer_episodic",
                    "explorer_extrinsic", "explorer_choice")


def departures(config: Config) -> list[tuple[str, Any, Any, str]]:
    """(field, this config's value, the paper's, why) for each field the agent reads where
    `config` departs from the paper preset's config for the same agent."""
    paper = dataclasses.asdict(make_config("paper", config.agent))
    mine = dataclasses.asdict(config)
    unread = ("preset", "agent") + (() if config.curiosity else CURIOSITY_FIELDS)
    return [(name, mine[name], paper[name], DEPARTURE_REASONS.get(name, "an override"))
            for name in FIELDS if name not in unread and mine[name] != paper[name]]


def _is_number(v: Any) -> bool:
    """An int or a float, not a bool (true would pass as 1)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _is_int(v: Any) -> bool:
    """An int, not a bool and not a float (3.0 would pass as 3 and break a shape)."""
    return isinstance(v, int) and not isinstance(v, bool)


def _check(cfg: Config) -> Config:
    def fail(name, allowed):
        raise InputError(f"Config.{name} = {getattr(cfg, name)!r}: {allowed}")

    if cfg.agent not in AGENTS:
        fail("agent", f"must be one of {sorted(AGENTS)}")
    if cfg.preset not in PRESETS:
        fail("preset", f"must be one of {sorted(PRESETS)}")
    for name, allowed in (("novelty", NOVELTIES), ("novelty_features", NOVELTY_FEATURES),
                          ("learner", LEARNERS), ("explorer_choice", EXPLORER_CHOICES),
                          ("epsilon_schedule", EPSILON_SCHEDULES)):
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
    positive_int = ("n_envs", "batch_size", "replay_capacity", "update_every", "train_iters",
                    "chunk_iters", "eval_episodes", "frames_per_trial", "untouched_time",
                    "epsilon_anneal_updates", "predictor_updates", "positive_tries")
    for name in positive_int:
        v = getattr(cfg, name)
        if not _is_int(v) or v < 1:
            fail(name, "must be an integer >= 1")
    for name in ("updates_per_iter", "warmup_iters", "select_episodes"):
        v = getattr(cfg, name)
        if not _is_int(v) or v < 0:
            fail(name, "must be an integer >= 0")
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
        if not isinstance(v, tuple) or not v or not all(_is_int(h) and h >= 1 for h in v):
            fail(name, "must be a non-empty tuple of positive integers")
    if cfg.scripted_explorer and (cfg.curiosity or cfg.n_kinds != 3):
        fail("scripted_explorer", "needs curiosity = false (the explorer is the scripted "
                                  "agent) and n_kinds = 3 (its actions)")
    if cfg.batch_size > cfg.replay_capacity:
        fail("batch_size", f"must be <= replay_capacity ({cfg.replay_capacity})")
    if cfg.n_envs > cfg.replay_capacity:
        fail("n_envs", f"must be <= replay_capacity ({cfg.replay_capacity})")
    for name in ("curiosity", "rmr", "scripted_explorer", "noise", "terminal_on_timeout",
                 "predict_delta", "normalized_actions", "explorer_random", "intrinsic_fresh",
                 "explorer_episodic", "twin_critics", "return_bound"):
        if not isinstance(getattr(cfg, name), bool):
            fail(name, "must be true or false")
    return cfg


FIELDS = {f.name: f for f in dataclasses.fields(Config)}


def require_overrides(overrides: dict[str, Any]) -> dict[str, Any]:
    """`overrides` if it leaves out preset and agent, which are chosen on their own (as
    `make_config`'s arguments), else an InputError naming the field."""
    for name in ("preset", "agent"):
        if name in overrides:
            raise InputError(f"{name} is chosen on its own (--{name}), not as a Config "
                             f"override (--set, --config)")
    return overrides


def make_config(preset: str = "quick", agent: str = "ce-rmr", **overrides: Any) -> Config:
    """The preset's config for an agent, with overrides; raises InputError naming a bad field."""
    if preset not in PRESETS:
        raise InputError(f"unknown preset {preset!r}: choose one of {sorted(PRESETS)}")
    if agent not in AGENTS:
        raise InputError(f"unknown agent {agent!r}: choose one of {sorted(AGENTS)}")
    unknown = sorted(set(overrides) - set(FIELDS))
    if unknown:
        raise InputError(f"unknown Config field(s): {', '.join(unknown)}")
    values = {**PRESETS[preset], **AGENTS[agent], **overrides, "preset": preset, "agent": agent}
    for name in ("hidden", "predictor_hidden"):
        if isinstance(values.get(name), list):
            values[name] = tuple(values[name])
    return _check(Config(**values))


def for_agent(config: Config, agent: str) -> Config:
    """`config` for another agent: its preset and fields, but those the agent sets
    (`AGENTS`), e.g. DDPG + CE of a DDPG + CE + RMR run's config."""
    values = {k: v for k, v in dataclasses.asdict(config).items()
              if k not in ("preset", "agent", *AGENTS.get(agent, {}))}
    return make_config(config.preset, agent, **values)  # refuses an unknown agent


def from_dict(values: dict[str, Any]) -> Config:
    """A config from `to_json`'s dict (e.g. a run directory's config.json), validated.

    A field the dict lacks (a run made before the field existed) takes Config's
    default, not the preset's: the defaults keep the behaviour of older runs.
    """
    values = {**{k: f.default for k, f in FIELDS.items() if k not in values}, **values}
    preset, agent = values.pop("preset", "quick"), values.pop("agent", "ce-rmr")
    return make_config(preset, agent, **values)
