"""Config, its presets and agents, and reading a run's config back (hfojax.learner.config,
hfojax.learner.presets)."""

import dataclasses
import json

import pytest

from hfojax.errors import InputError
from hfojax.learner.config import REMOVED, from_dict
from hfojax.learner.presets import AGENTS, DEPARTURE_REASONS, PRESETS, departures, make_config


@pytest.mark.parametrize("preset", sorted(PRESETS))
@pytest.mark.parametrize("agent", sorted(AGENTS))
def test_every_preset_and_agent_makes_a_config_that_reads_back(preset, agent):
    config = make_config(preset, agent)
    assert from_dict(json.loads(config.to_json())) == config


def test_tiny_is_quick_at_small_sizes():
    quick, tiny = make_config("quick"), make_config("tiny")
    changed = {k for k, v in dataclasses.asdict(tiny).items() if dataclasses.asdict(quick)[k] != v}
    assert changed == {"preset", "n_envs", "hidden", "predictor_hidden", "batch_size",
                       "replay_capacity", "frames_per_trial", "untouched_time", "warmup_iters",
                       "updates_per_iter", "train_iters", "chunk_iters"}


def test_departures_say_why_in_words_of_their_own():
    assert not any("RESULTS" in why for why in DEPARTURE_REASONS.values())
    why = {name: reason for name, _, _, reason in departures(make_config("quick", "ce-rmr"))}
    assert why["positive_fraction"] == DEPARTURE_REASONS["positive_fraction"]


def test_a_removed_field_at_its_old_default_is_dropped():
    """A run directory written before the switches were removed (its config.json holds
    them, off) still loads, as the same config."""
    config = make_config("quick", "ce")
    old = {**json.loads(config.to_json()), **REMOVED}
    assert from_dict(old) == config


@pytest.mark.parametrize("name, value", [
    ("twin_critics", True), ("return_bound", True), ("scripted_explorer", True),
    ("explorer_episodic", False), ("predictor_updates", 8), ("explorer_choice", "episode"),
    ("predictor_updates", True)])  # true == 1, but not the value that left it off
def test_a_removed_field_that_was_on_is_refused_naming_the_commit(name, value):
    values = {**json.loads(make_config("quick", "ce").to_json()), name: value}
    with pytest.raises(InputError) as err:
        from_dict(values)
    message = str(err.value)
    assert "\n" not in message
    assert f"Config.{name} = {value!r}" in message and "removed after commit 88319a0" in message


def test_an_unknown_field_is_refused():
    with pytest.raises(InputError, match="no_such_field"):
        from_dict({"no_such_field": 1})
