"""Files and model checkpoints that a crash cannot leave half-written."""

import os
import tempfile
from pathlib import Path

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback


def write_atomically(path: str | Path, text: str | bytes) -> Path:
    """
    Write ``text`` (or bytes) to a temporary file beside ``path``, then rename it over ``path``: a reader sees
    the old file or the whole new one, never a part.

    :return: the path written
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "wb" if isinstance(text, bytes) else "w") as file:
            file.write(text)
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path


def save_atomically(model: BaseAlgorithm, path: str | Path) -> Path:
    """
    Save to a temporary file beside ``path``, then rename it over ``path``: the file on disk is
    always a complete model, the old or the new one.

    :return: the path written
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.tmp")
    model.save(temporary)
    saved = temporary if temporary.exists() else temporary.with_suffix(temporary.suffix + ".zip")
    with open(saved, "rb") as file:
        os.fsync(file.fileno())
    os.replace(saved, path)
    return path


class AtomicCheckpointCallback(BaseCallback):
    """
    Save the model atomically (:func:`save_atomically`) to one file at the end of every
    ``every`` episodes and at the end of training.

    :param path: the checkpoint file (``.zip``)
    :param every: episodes between two saves
    :param verbose: 1 prints each save
    """

    def __init__(self, path: str | Path, every: int = 1, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.path, self.every, self.episodes = Path(path), every, 0

    def _on_step(self) -> bool:
        self.episodes += int(self.locals["dones"].sum())
        if self.locals["dones"].any() and self.episodes % self.every == 0:
            self._save()
        return True

    def _on_training_end(self) -> None:
        self._save()

    def _save(self) -> None:
        save_atomically(self.model, self.path)
        if self.verbose:
            print(f"checkpoint: {self.path} ({self.model.num_timesteps} steps)")
