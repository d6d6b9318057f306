"""The golden replay: both public recordings of the real server pass in float32."""

import json
import os

import pytest

from hfojax.env import golden

FILES = golden.RECORDINGS  # shipped with the package (hfojax/env/recordings)


@pytest.mark.parametrize("path", FILES, ids=os.path.basename)
def test_golden_file_within_tolerance(path):
    results = golden.replay_file(path)
    assert set(results) >= {"dash", "turn", "kick", "out_goal", "collision", "tackle", "random"}
    bad = {cat: r for cat, r in results.items() if not r.ok()}
    assert not bad, golden.format_table(path, results)


def test_cli_exit_codes(tmp_path, capsys):
    assert golden.main([]) == 0  # the shipped recordings
    not_golden = tmp_path / "x.jsonl"
    not_golden.write_text(json.dumps({"type": "episode"}) + "\n")
    assert golden.main([str(not_golden)]) == 2
    assert "not a golden header" in capsys.readouterr().err


def test_parse_command():
    assert golden.parse_command("(dash 100 45)") == (0, 100.0, 45.0)
    assert golden.parse_command("(turn -30.5)") == (1, 0.0, -30.5)
    assert golden.parse_command(None)[0] == 4
    with pytest.raises(golden.GoldenFormatError):
        golden.parse_command("(catch 10)")
