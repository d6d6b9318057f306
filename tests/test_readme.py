"""The README's environment example runs as written (its training example is
`make_train` at a preset, which tests/test_train.py covers at a tiny size)."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), re.S)


def test_the_environment_example_runs():
    pytest.importorskip("gymnasium")
    env_block = next(b for b in python_blocks() if "HFOEnv()" in b)
    scope: dict = {}
    exec(compile(env_block, str(README), "exec"), scope)
    assert scope["reward"].shape == () and scope["envs"].num_envs == 1024
    scope["envs"].close()
