"""Atomic checkpoints: the file on disk is always a complete model."""

import gymnasium as gym
import pytest
from helpers import rewritten

import sb3_selfreflect.envs  # noqa: F401  (registers the ids)
from sb3_selfreflect import SelfReflectAC
from sb3_selfreflect.common.checkpoints import AtomicCheckpointCallback, save_atomically, write_atomically


def test_a_crash_while_saving_keeps_the_previous_checkpoint(tmp_path, monkeypatch) -> None:
    model = SelfReflectAC("BlendedPolicy", gym.make("GridHoming-v0", step_reward=0.07), seed=0)
    path = save_atomically(model, tmp_path / "model.zip")
    before = path.read_bytes()
    model.learn(200)

    def crash(target, *args, **kwargs) -> None:
        target.write(b"half a zip")  # SB3 saves into the file object it is given
        raise KeyboardInterrupt

    monkeypatch.setattr(model, "save", crash)
    with pytest.raises(KeyboardInterrupt):
        save_atomically(model, path)
    assert path.read_bytes() == before
    assert SelfReflectAC.load(path).num_timesteps == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.zip"]  # the half-written file is gone


def test_callback_saves_after_every_episode(tmp_path) -> None:
    model = SelfReflectAC("BlendedPolicy", gym.make("GridHoming-v0", step_reward=0.07), seed=0)
    callback = AtomicCheckpointCallback(tmp_path / "ckpt.zip", every=1)
    model.learn(300, callback=callback)
    assert callback.episodes == len(model.episode_history) >= 2
    loaded = SelfReflectAC.load(tmp_path / "ckpt.zip")
    assert loaded.num_timesteps == model.num_timesteps and loaded.episode_history == model.episode_history
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt.zip"]


def test_a_crash_while_writing_a_file_keeps_the_previous_one(tmp_path, monkeypatch) -> None:
    path = tmp_path / "deep/result.json"
    assert write_atomically(path, '{"a": 1}') == path
    assert path.read_text() == '{"a": 1}'
    picture = write_atomically(tmp_path / "map.png", b"\x89PNG\r\n\x1a\n\x00\xff")
    assert picture.read_bytes() == b"\x89PNG\r\n\x1a\n\x00\xff"  # bytes as they are, no text encoding

    def crash(*args, **kwargs) -> None:
        raise OSError("disk full")

    monkeypatch.setattr("os.fsync", crash)
    with pytest.raises(OSError, match="disk full"):
        write_atomically(path, '{"a": 2}')
    assert path.read_text() == '{"a": 1}'
    assert sorted(p.name for p in path.parent.iterdir()) == ["result.json"]  # no temporary left behind


@pytest.mark.parametrize("member", ["policy.pth", "pytorch_variables.pth"])
def test_a_model_with_a_file_torch_cannot_read_is_a_clear_error(tmp_path, member: str) -> None:
    model = SelfReflectAC("BlendedPolicy", gym.make("GridHoming-v0"), seed=0)
    model.save(tmp_path / "good.zip")
    rewritten(tmp_path / "good.zip", tmp_path / "bad.zip", member, b"not a torch state")
    with pytest.raises(
        ValueError, match=r"cannot load the model .*bad\.zip: one of its files is not a saved torch state"
    ):
        SelfReflectAC.load(tmp_path / "bad.zip")
    (tmp_path / "cut.zip").write_bytes((tmp_path / "good.zip").read_bytes()[:300])
    with pytest.raises(ValueError, match=r"cut\.zip"):
        SelfReflectAC.load(tmp_path / "cut.zip")
    assert SelfReflectAC.load(tmp_path / "good.zip").num_timesteps == 0
