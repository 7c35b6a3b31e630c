"""The one episode record: what the model, the protocol and the robot write, and reading it back."""

import json

import numpy as np
import pytest
from helpers import ScriptedFeatureEnv
from stable_baselines3.common.callbacks import StopTrainingOnMaxEpisodes

from sb3_selfreflect import EpisodeRecord, SelfReflectAC


def test_to_dict_is_json_ready_and_from_dict_inverts_it() -> None:
    record = EpisodeRecord(4, 37, 1.5, True, False, False, 120, "reflect", {"pose": [0.1, 0.2, 0.3]})
    fields = json.loads(json.dumps(record.to_dict()))
    assert fields["episode"] == 5 and fields["phase"] == "cooldown" and fields["length"] == 37
    assert EpisodeRecord.from_dict(fields) == record
    assert record.number == 5 and EpisodeRecord(0, 1, 0.0, True, False, True).phase == "train"


def test_from_info_reads_monitor_and_keeps_the_asked_ground_truth() -> None:
    info = {
        "episode": {"l": 12, "r": np.float32(0.75), "t": 0.3},
        "is_success": np.bool_(True),
        "pose": np.array([0.12345, -1.0, 3.0]),
        "oracle_steps": np.int64(9),
        "not_kept": "x",
    }
    record = EpisodeRecord.from_info(
        2, info, truncated=False, learned=True, end_timestep=40, keep=("pose", "oracle_steps", "absent")
    )
    assert (record.index, record.length, record.episode_return, record.success) == (2, 12, 0.75, True)
    assert record.end_info == {"pose": [0.123, -1.0, 3.0], "oracle_steps": 9}
    json.dumps(record.to_dict())
    # Without is_success, success is "not truncated".
    assert not EpisodeRecord.from_info(0, {"episode": {"l": 500, "r": 0.0}}, truncated=True, learned=True).success


def test_the_model_records_every_episode_with_its_timestep() -> None:
    features = np.random.default_rng(0).uniform(0, 1, (4, 3))
    model = SelfReflectAC("BlendedPolicy", ScriptedFeatureEnv(features, np.array([0.1, 0.2, 0.9])), seed=0)
    model.learn(100, callback=StopTrainingOnMaxEpisodes(3))
    assert [(e.index, e.length, e.end_timestep, e.learned) for e in model.episode_history] == [
        (0, 3, 3, True),
        (1, 3, 6, True),
        (2, 3, 9, True),
    ]
    assert all(e.episode_return == pytest.approx(1.2) for e in model.episode_history)
