"""The agents and presets: the paper's four learning systems and the settings they run at.

Agents are configs, not code paths (`AGENTS`): DDPG, DDPG + CE, DDPG + CE +
RMR, and DDPG with the hand-crafted reward differ only in fields. Presets
(`PRESETS`): `paper` (the paper's text), `reference` (the authors' code),
`quick` (the mechanism in an hour on 2 cores) and `long` (the paper's result
in an afternoon), all on the same task and rules, and `tiny` (a smoke test of
every part in seconds). Build one with `make_config(preset, agent,
**overrides)`; it is validated (`hfojax.learner.config`); a preset may give an agent
its own fields (`PRESET_AGENTS`: `long`'s lengths). `departures` says
where a preset departs from the paper, and why.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from hfojax.env.params import REWARD_BINARY, REWARD_HAND_CRAFTED
from hfojax.errors import InputError
from hfojax.learner.config import CURIOSITY_FIELDS, FIELDS, Config, build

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
    # iteration) at 128-128, with the exploiter that learns from the explorer's goals (a Q
    # per kind, advantage learning, the paper's s' target, the explorer paid for goals, a
    # quarter of each exploiter batch from goal episodes), the curiosity error over what a
    # turn does not change, and the reference code's selection after every chunk.
    "quick": dict(
        n_envs=128, normalized_actions=True, hidden=(128, 128), predictor_hidden=(128, 128),
        init_std=0.0, lr_actor=1e-4, lr_critic=1e-3, tau=5e-3, batch_size=128,
        replay_capacity=500_000, updates_per_iter=4, warmup_iters=600, epsilon_schedule="paper",
        epsilon_factor=0.995, explorer_random_rate=1e-4, novelty_features="unturned",
        learner="mp-dqn", advantage_alpha=0.9, explorer_extrinsic=10.0, predict_delta=False,
        positive_fraction=0.25, train_iters=15_000, chunk_iters=1_000, eval_episodes=1000,
        select_episodes=200),
}
# 2 cores in an afternoon: the paper's result, the same learner as `quick` trained longer.
PRESETS["long"] = {**PRESETS["quick"], "train_iters": 40_000}
# A smoke test, not a result: `quick`'s learner at sizes that run every part (warm-up,
# updates, two chunks, selection) in seconds; the tests train it.
PRESETS["tiny"] = {**PRESETS["quick"], "n_envs": 8, "hidden": (16,), "predictor_hidden": (16,),
                   "batch_size": 16, "replay_capacity": 2000, "frames_per_trial": 30,
                   "untouched_time": 20, "warmup_iters": 40, "updates_per_iter": 1,
                   "train_iters": 80, "chunk_iters": 40}

# A preset's fields for one agent, applied after the preset's and the agent's
# (`make_config`). `long`'s lengths: at 60,000 iterations the CE agents meet their bars
# where at 40,000 they did not, and DDPG and the hand-crafted agent are done by 40,000
# (measured at commit 8d62699 on 2026-12-25, 2-core AMD EPYC of CPU family 26).
PRESET_AGENTS: dict[str, dict[str, dict[str, Any]]] = {
    "long": {"ce": {"train_iters": 60_000}, "ce-rmr": {"train_iters": 60_000},
             "ddpg": {"train_iters": 40_000}, "ddpg-shaped": {"train_iters": 40_000}},
}
# Why a preset gives a field per agent (`departures`), the measurement that chose it.
PRESET_AGENT_REASONS: dict[str, dict[str, str]] = {
    "long": {"train_iters": (
        "per agent, as measured at commit 8d62699 on 2026-12-25 on a 2-core AMD EPYC of CPU "
        "family 26: at 60,000 iterations the best kept exploiter tested 0.944 for CE and 0.910 "
        "for CE + RMR, where at 40,000 they tested 0.786 and 0.555; DDPG tested 0.000 in every "
        "test and the hand-crafted agent's best kept 0.984 at 40,000")},
}

# Why each preset's field departs from the paper (`departures`): what was measured.
DEPARTURE_REASONS = {
    "n_envs": "the prototype's learner for 2 cores ([F]): 128 episodes in parallel",
    "updates_per_iter": "1 update per 32 transitions ([F]): at 1 per 256 every agent, the "
                        "hand-crafted one included, tested at 0.000",
    "batch_size": "the prototype's learner ([F])",
    "normalized_actions": "the actor works in [-1, 1] units, its critic's inputs of one scale",
    "hidden": "128-128 learns as the prototype's 256-256 did, at a third of the cost per "
              "iteration",
    "predictor_hidden": "keeps the curiosity's cost down ([Q])",
    "init_std": "the prototype's learner ([F])",
    "lr_actor": "the prototype's learner ([F])",
    "tau": "the prototype's learner ([F])",
    "warmup_iters": "600 iterations of 128 episodes, where the reference code waits 1,000 steps",
    "epsilon_factor": "the paper names no value; 0.995 per goal ([Q])",
    "explorer_random_rate": "the explorer's random share falls in the shorter run ([Q])",
    "novelty_features": "with all features a turn pays the explorer most and no explorer scores "
                        "within the preset; without what a turn changes the explorers take "
                        "off; the paper's: --set novelty_features=all",
    "train_iters": "sized to the preset's time on 2 cores",
    "chunk_iters": "metrics, checkpoints and the selection every 1,000 iterations",
    "select_episodes": "the reference code's selection of the best exploiter",
    "learner": "a Q per kind (MP-DQN): the explorer takes off sooner",
    "advantage_alpha": "advantage learning: the exploiter learns from the goals it is shown",
    "explorer_extrinsic": "a goal, which ends the explorer's stream of curiosity, pays it",
    "positive_fraction": "goals in every exploiter batch: 4 of 4 seeds learnt by 40,000 "
                         "iterations where 1 of 4 did without",
}


def departures(config: Config) -> list[tuple[str, Any, Any, str]]:
    """(field, this config's value, the paper's, why) for each field the agent reads where
    `config` departs from the paper preset's config for the same agent."""
    paper = dataclasses.asdict(make_config("paper", config.agent))
    mine = dataclasses.asdict(config)
    unread = ("preset", "agent") + (() if config.curiosity else CURIOSITY_FIELDS)
    own = PRESET_AGENTS.get(config.preset, {}).get(config.agent, {})
    own_why = PRESET_AGENT_REASONS.get(config.preset, {})

    def why(name):  # a per-agent value the config still holds has its own reason
        if name in own and own[name] == mine[name]:
            return own_why.get(name, DEPARTURE_REASONS.get(name, "an override"))
        return DEPARTURE_REASONS.get(name, "an override")

    return [(name, mine[name], paper[name], why(name))
            for name in FIELDS if name not in unread and mine[name] != paper[name]]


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
    return build({**PRESETS[preset], **AGENTS[agent],
                  **PRESET_AGENTS.get(preset, {}).get(agent, {}), **overrides,
                  "preset": preset, "agent": agent})


def for_agent(config: Config, agent: str) -> Config:
    """`config` for another agent: its preset and fields, but those the agent sets
    (`AGENTS`), e.g. DDPG + CE of a DDPG + CE + RMR run's config."""
    values = {k: v for k, v in dataclasses.asdict(config).items()
              if k not in ("preset", "agent", *AGENTS.get(agent, {}))}
    return make_config(config.preset, agent, **values)  # refuses an unknown agent
