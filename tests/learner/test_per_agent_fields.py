"""A preset's per-agent fields (`presets.PRESET_AGENTS`): `long`'s lengths per agent."""

import pytest

from hfojax.learner.presets import (DEPARTURE_REASONS, PRESET_AGENT_REASONS, PRESET_AGENTS,
                                    departures, make_config)
from hfojax.study.fifo_prefix import share_fifo_prefix


def test_long_gives_each_agent_its_length_and_an_override_wins():
    lengths = {a: make_config("long", a).train_iters for a in ("ddpg", "ce", "ce-rmr", "ddpg-shaped")}
    assert lengths == {"ddpg": 40_000, "ce": 60_000, "ce-rmr": 60_000, "ddpg-shaped": 40_000}
    assert {make_config("quick", a).train_iters for a in lengths} == {15_000}
    assert {make_config("long", a, train_iters=90).train_iters for a in lengths} == {90}


@pytest.mark.parametrize("overrides", [{}, {"positive_fraction": 0}])
def test_the_ce_agents_of_long_still_share_the_fifo_prefix(overrides):
    """Both CE agents have 60,000 iterations: their configs differ in rmr alone."""
    assert share_fifo_prefix({a: make_config("long", a, **overrides) for a in ("ce", "ce-rmr")})


def test_per_agent_fields_are_departures_with_their_measurement():
    why = PRESET_AGENT_REASONS["long"]
    assert set(why) == {f for fields in PRESET_AGENTS["long"].values() for f in fields}
    assert not any("RESULTS" in text or '"' in text for text in why.values())
    for agent in ("ddpg", "ce"):
        found = {d[0]: d for d in departures(make_config("long", agent))}
        assert found["train_iters"][1] == make_config("long", agent).train_iters
        assert found["train_iters"][3] == why["train_iters"] and "8d62699" in why["train_iters"]
    # an override of the length is not the measurement's
    found = {d[0]: d for d in departures(make_config("long", "ce", train_iters=90))}
    assert found["train_iters"][3] == DEPARTURE_REASONS["train_iters"]
