"""The paper's protocol end to end, shortened: records, stages, figures, TensorBoard, the script."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sb3_selfreflect.protocol import (
    PROTOCOL_WORLD,
    ProtocolConfig,
    format_table,
    protocol_world,
    run_protocol,
    stage_summary,
)

ROOT = Path(__file__).resolve().parents[1]
SHORT = dict(
    training_episodes=3,
    cooldown_episodes=2,
    max_episode_steps=25,
    exploration_images=80,
    feature_kwargs=dict(epochs=100),
)


@pytest.mark.parametrize("algo", ["selfreflect_ac", "a2c"])
def test_protocol_writes_records_stages_figures_and_logs(tmp_path, algo: str) -> None:
    reflection = {} if algo == "selfreflect_ac" else None
    result = run_protocol(
        ProtocolConfig(seed=1, algo=algo, reflection_kwargs=reflection, **SHORT), tmp_path, verbose=False
    )
    records = result["records"]
    assert [r["phase"] for r in records] == ["train"] * 3 + ["cooldown"] * 2
    assert [r["episode"] for r in records] == [1, 2, 3, 4, 5]
    assert all(1 <= r["steps"] <= 25 and 0 <= r["deep_nrb"] <= 1 and r["oracle_steps"] > 0 for r in records)
    assert json.loads((tmp_path / "episodes.json").read_text())["records"] == records
    assert {s["name"][:7] for s in result["stages"]} == {"stage 1", "stage 2", "stage 3"}
    assert (tmp_path / "fig3_steps.png").stat().st_size > 5000
    assert (tmp_path / "fig4_parameters.png").exists() == (algo == "selfreflect_ac")
    assert (tmp_path / "features.npz").exists() and (tmp_path / "model.zip").exists()
    assert list((tmp_path / "tensorboard").rglob("events.out.tfevents*"))
    table = format_table(result)
    assert "stage 3: cool-down" in table and table.count("\n") >= 8


def test_stage_summary_follows_the_papers_split() -> None:
    records = [dict(episode=i, steps=10 * i, success=i % 2 == 0) for i in range(1, 36)]
    stages = stage_summary(records, 30)
    assert [(s["first"], s["last"]) for s in stages] == [(1, 9), (10, 30), (31, 35)]
    assert stages[0]["mean_steps"] == 50.0 and stages[2]["mean_steps"] == 330.0


def test_reproduce_paper_script_flags(tmp_path) -> None:
    with pytest.raises(ValueError, match="algo='sac'"):
        ProtocolConfig(algo="sac")
    with pytest.raises(ValueError, match="reflection needs SelfReflectAC"):
        ProtocolConfig(algo="ppo")
    run = subprocess.run(
        [sys.executable, str(ROOT / "scripts/reproduce_paper.py"), "--help"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert run.returncode == 0 and "--seed" in run.stdout and "--json" in run.stdout and "--world" in run.stdout


def test_world_overrides_are_read_as_yaml_and_checked() -> None:
    world = protocol_world(["layout=block", "forward_step=0.25", "terminate_on_success=false"])
    assert world == {**PROTOCOL_WORLD, "layout": "block", "forward_step": 0.25, "terminate_on_success": False}
    assert protocol_world() == PROTOCOL_WORLD and protocol_world() is not PROTOCOL_WORLD
    for bad in ("layout", "=block", "forward step=1"):
        with pytest.raises(ValueError, match="is not KEY=VALUE"):
            protocol_world([bad])
