"""Files and model checkpoints that a crash cannot leave half-written."""

import io
import os
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# Read once, at import: setting the umask to read it is not safe while other threads create files.
_UMASK = _read_umask()


def _write_atomically(path: str | Path, write: Callable[[io.BufferedWriter], object]) -> Path:
    """
    ``write`` into a new file beside ``path`` (created exclusively, under a name no one can predict),
    flush it to disk and rename it over ``path``: a reader sees the old file or the whole new one, a
    link planted beside the target is never followed, and a link at ``path`` is replaced, not written
    through. The file keeps the permissions of the one it replaces (a new one gets the umask's).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "wb") as file:
            write(file)
            file.flush()
            os.fsync(file.fileno())
        try:
            replaced = os.lstat(path)
            mode = stat.S_IMODE(replaced.st_mode) if stat.S_ISREG(replaced.st_mode) else None
        except FileNotFoundError:
            mode = None
        os.chmod(temporary, mode if mode is not None else 0o666 & ~_UMASK)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path


def write_atomically(path: str | Path, text: str | bytes) -> Path:
    """
    Write ``text`` (or bytes) so that a crash leaves the old file or the whole new one
    (:func:`_write_atomically`).

    :return: the path written
    """
    data = text if isinstance(text, bytes) else text.encode()
    return _write_atomically(path, lambda file: file.write(data))


def save_atomically(model: BaseAlgorithm, path: str | Path) -> Path:
    """
    Save ``model`` so that the file on disk is always a complete model, the old or the new one
    (:func:`_write_atomically`).

    :return: the path written
    """
    return _write_atomically(path, model.save)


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
