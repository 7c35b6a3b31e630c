"""Experience logs written as they happen: a JSON line and a JPEG per transition, flushed to disk."""

import json
import os
import time
from pathlib import Path
from typing import Any, TextIO

import cv2
import numpy as np


class TransitionLog:
    """
    One folder per run: ``episode_0001.jsonl`` per episode, one JSON object a line, and the
    images under ``images/``. Every line is flushed and synced when written, so a crash loses
    nothing that happened before it.

    :param folder: where to write (created)
    """

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        (self.folder / "images").mkdir(parents=True, exist_ok=True)
        self.episode = 0
        self._file: TextIO | None = None

    def start_episode(self, episode: int) -> None:
        """Open the file of episode ``episode`` (1-based)."""
        self.close()
        self.episode = episode
        self._file = open(self.folder / f"episode_{episode:04d}.jsonl", "a", encoding="utf-8")  # noqa: SIM115

    def write(self, record: dict[str, Any], image: np.ndarray | None = None) -> None:
        """
        Append one record (and its RGB image as JPEG, named in the record's ``image`` field).

        :param record: JSON-serialisable fields
        :param image: (H, W, 3) uint8 RGB
        """
        if self._file is None:
            self.start_episode(self.episode + 1)
        record = {"time": time.time(), "episode": self.episode, **record}
        if image is not None:
            name = f"images/e{self.episode:04d}_{record.get('kind', 'x')}_{record.get('step', 0):04d}.jpg"
            cv2.imwrite(str(self.folder / name), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
            record["image"] = name
        if self._file is None:
            raise RuntimeError("TransitionLog.write before start_episode")
        self._file.write(json.dumps(record, default=_plain) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        """Close the current episode's file."""
        if self._file is not None:
            self._file.close()
            self._file = None


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"cannot log a {type(value).__name__}")


def read_log(folder: str | Path) -> list[dict[str, Any]]:
    """:return: every record of a run, episode by episode, in the order written"""
    records: list[dict[str, Any]] = []
    for path in sorted(Path(folder).glob("episode_*.jsonl")):
        records.extend(json.loads(line) for line in path.read_text().splitlines() if line.strip())
    return records
