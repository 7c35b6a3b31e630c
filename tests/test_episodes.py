"""The one episode record: what the model, the protocol and the robot write, and reading it back."""

import json

import numpy as np
import pytest
from helpers import ScriptedFeatureEnv
from stable_baselines3.common.callbacks import StopTrainingOnMaxEpisodes

from sb3_selfreflect import EpisodeRecord, SelfReflectAC
from sb3_selfreflect.common.episodes import episode_success
from sb3_selfreflect.experiments.protocol import protocol_record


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


@pytest.mark.parametrize(
    ("info", "truncated", "key", "success"),
    [
        ({"is_success": True}, False, "is_success", True),
        ({"is_success": False}, False, "is_success", False),
        ({"is_success": True}, True, "is_success", False),  # in the goal at the cap, not stopped: not arrived
        ({}, False, "is_success", True),  # the world gives no key: ending is success
        ({}, True, "is_success", False),
        ({"is_success": False}, False, None, True),  # no key asked: the world's ground truth is not read
        ({"done_well": np.bool_(False)}, False, "done_well", False),
    ],
)
def test_one_definition_of_success(info: dict, truncated: bool, key: str | None, success: bool) -> None:
    assert episode_success(info, truncated, key) is success


def test_the_model_the_records_and_the_protocol_share_it() -> None:
    # An episode cut by the cap while the world says "success": the model's history, a record from
    # its info and the protocol's record all say failed.
    info = {"episode": {"l": 5, "r": 1.0}, "is_success": True}
    assert not EpisodeRecord.from_info(0, info, truncated=True, learned=True).success
    assert not protocol_record(0, info, truncated=True, learned=True).success

    class Cut(ScriptedFeatureEnv):
        def step(self, action):
            observation, reward, _, _, info = super().step(action)
            return observation, reward, False, self.t >= 2, {**info, "is_success": True}

    features = np.random.default_rng(0).uniform(0, 1, (4, 3))
    model = SelfReflectAC("BlendedPolicy", Cut(features, np.array([0.1, 0.2, 0.9])), seed=0)
    model.learn(4)
    assert model.episode_history and not any(e.success for e in model.episode_history)
    assert all(e.truncated for e in model.episode_history)
    assert not any(e.judged_success for e in model.episode_history)


@pytest.mark.parametrize(("key", "judged"), [(None, True), ("is_success", False)])
def test_the_models_record_holds_the_worlds_success_beside_its_own_judgement(key: str | None, judged: bool) -> None:
    # A false stop: the learner ends the episode believing it arrived; the world says it did not.
    class FalseStop(ScriptedFeatureEnv):
        def step(self, action):
            observation, reward, terminated, truncated, info = super().step(action)
            return observation, reward, terminated, truncated, {**info, "is_success": False}

    features = np.random.default_rng(0).uniform(0, 1, (4, 3))
    model = SelfReflectAC("BlendedPolicy", FalseStop(features, np.array([0.1, 0.2, 0.9])), success_key=key, seed=0)
    model.learn(100, callback=StopTrainingOnMaxEpisodes(2))
    assert [(e.success, e.judged_success, e.truncated) for e in model.episode_history] == [(False, judged, False)] * 2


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
