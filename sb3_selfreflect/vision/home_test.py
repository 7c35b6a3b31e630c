"""
The home test: "is this view home?" decided against views of near places, as place recognition
decides it. The paper stops when DeepNRB passes 0.97; views just outside home pass that too. Here
the operator also places the robot at a ring of known places just outside home, facing the poster
(:func:`near_miss_poses`), and the threshold is raised until none of those views passes: the
largest recall at 100 % precision on them.
"""

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sb3_selfreflect.vision.features import DeepNRBFeatures

# The paper's threshold: the test never calls home what the paper would not.
PAPER_THRESHOLD = 0.97
# Metres from home of the operator's near-miss rings: beyond the 0.4 m a success counts within.
NEAR_MISS_RADII: tuple[float, ...] = (0.45, 0.55, 0.7)
_FORMAT = "sb3-selfreflect HomeTest 1"


def near_miss_poses(
    home: tuple[float, float, float],
    poster: tuple[float, float],
    radii: tuple[float, ...] = NEAR_MISS_RADII,
    bearings: int = 16,
    heading_offsets: tuple[float, ...] = (-20.0, 0.0, 20.0),
) -> np.ndarray:
    """
    Where an operator puts the robot for the near-miss snapshots: on rings around home, facing the
    poster (and a little off it). Poses inside a wall are for the caller to drop.

    :param home: home's (x, y, heading), metres and radians
    :param poster: the poster's (x, y)
    :param radii: metres from home
    :param bearings: places per ring, evenly round it
    :param heading_offsets: degrees off the bearing of the poster
    :return: (n, 3) poses
    """
    poses: list[tuple[float, float, float]] = []
    for radius in radii:
        for angle in np.linspace(0.0, 2 * np.pi, bearings, endpoint=False):
            x, y = home[0] + radius * np.cos(angle), home[1] + radius * np.sin(angle)
            facing = np.arctan2(poster[1] - y, poster[0] - x)
            poses.extend((x, y, facing + np.deg2rad(offset)) for offset in heading_offsets)
    return np.array(poses)


@dataclass(frozen=True)
class HomeTest:
    """
    Home when DeepNRB reaches ``threshold``.

    :param threshold: DeepNRB at which a view is home
    """

    threshold: float = PAPER_THRESHOLD

    def __post_init__(self) -> None:
        if not 0 < self.threshold <= 1:
            raise ValueError(f"threshold={self.threshold!r} must lie in (0, 1]")

    @classmethod
    def calibrate(
        cls, features: DeepNRBFeatures, near_misses: np.ndarray, margin: float = 0.0, floor: float = PAPER_THRESHOLD
    ) -> "HomeTest":
        """
        The lowest threshold at which no near-miss view is home (and never below ``floor``).

        :param features: the fitted features
        :param near_misses: (n, H, W, 3) views from just outside home (:func:`near_miss_poses`)
        :param margin: added to the highest near-miss DeepNRB
        :param floor: the threshold's least value
        """
        highest = float(features.deep_nrb(near_misses).max())
        return cls(float(min(1.0, max(floor, np.nextafter(highest, 2.0) + margin))))

    def save(self, path: str | Path) -> Path:
        """Write the test to a JSON file; :return: the path written"""
        path = Path(path)
        path.write_text(json.dumps({"format": _FORMAT, **asdict(self)}))
        return path

    @classmethod
    def load(cls, path: str | Path) -> "HomeTest":
        """:raises ValueError: naming the file, for one :meth:`save` did not write"""
        try:
            data = json.loads(Path(path).read_text())
            if not isinstance(data, dict) or data.pop("format", None) != _FORMAT:
                raise ValueError(f"not a {_FORMAT!r} file")
            return cls(**data)
        except (OSError, ValueError, TypeError) as error:  # json.JSONDecodeError is a ValueError
            raise ValueError(f"{path}: cannot read a home test ({error})") from error

    def __call__(self, nrb: np.ndarray | float) -> np.ndarray:
        """:return: whether each DeepNRB is home"""
        return np.asarray(nrb, dtype=np.float64) >= self.threshold  # float32 DeepNRB would round the threshold
