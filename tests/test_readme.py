"""The README's Python example runs as written."""

import os
import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
pytestmark = pytest.mark.slow


def test_readme_quick_start_runs(tmp_path, monkeypatch) -> None:
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "the README has no Python example"
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)
    assert (tmp_path / "frozen_lake_selfreflect.zip").exists()
    assert any(name.startswith("SelfReflectAC_") for name in os.listdir(tmp_path / "runs"))
    # The defaults learned the lake: the greedy policy walks the 6-step shortest path home.
    model, env = namespace["model"], namespace["env"]
    obs, _ = env.reset()
    for _ in range(6):
        obs, reward, terminated, _, _ = env.step(int(model.predict(obs, deterministic=True)[0]))
    assert terminated and reward == 1.0
