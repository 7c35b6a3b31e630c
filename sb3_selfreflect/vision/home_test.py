"""
The home test: "is this view home?" decided against views of near places, as place recognition
decides it. The paper stops when DeepNRB passes 0.97; views just outside home pass that too, and
views from most of home's 0.4 m do not. Here the identification stage also takes

- more snapshots of home (:data:`HOME_VIEWS`: in front of home up to the poster's wall, beside
  home, and over wider turns than the paper's goal views), the views the test compares with, and
- near-miss views at a ring of known places just outside home, facing the poster
  (:func:`near_miss_poses`),

and the threshold is raised until none of the near misses passes: the largest recall at 100 %
precision on them (``docs/RESULTS.md``, "The home test").
"""

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sb3_selfreflect.vision.features import DeepNRBFeatures

# The paper's threshold: the test never calls home what the paper would not.
PAPER_THRESHOLD = 0.97
# Metres from home of the operator's near-miss rings: on and beyond the 0.4 m a success counts
# within (without the 0.4 m ring, 12 of 350 protocol episodes stopped 0.42-0.52 m from home).
NEAR_MISS_RADII: tuple[float, ...] = (0.4, 0.45, 0.55, 0.7)
_FORMAT = "sb3-selfreflect HomeTest 2"


@dataclass(frozen=True)
class ViewPlaces:
    """
    One set of snapshots: the places the operator puts the robot at, in home's frame, and the
    headings it turns through at each, centred on the bearing of the poster.

    :param places: (metres to the left of home's heading, metres ahead of home) of each place
    :param spread: degrees between the first and the last heading
    :param n: headings per place
    """

    places: tuple[tuple[float, float], ...]
    spread: float
    n: int

    def __post_init__(self) -> None:
        if not self.places or self.n < 1 or not 0 <= self.spread < 360:
            raise ValueError(f"ViewPlaces needs places, n >= 1 and a spread in [0, 360), got {self!r}")


# What the bench measured (docs/history/BENCHMARKS.md, issue 40): with only the paper's goal views
# (0.1 m in front of home to 0.15 m behind, over 30 degrees) 43 % of the poses within 0.3 m of home
# find no passing view within 3 actions, most of them between home and the poster's wall.
HOME_VIEWS: tuple[ViewPlaces, ...] = (
    ViewPlaces(tuple((0.0, float(ahead)) for ahead in np.round(np.arange(-0.15, 0.3001, 0.025), 3)), 90.0, 13),
    # Close to the wall the poster's stripes shift fast as the robot turns: finer turns there.
    ViewPlaces(((0.0, 0.15), (0.0, 0.2), (0.0, 0.25), (0.0, 0.3)), 90.0, 25),
    ViewPlaces(tuple((side, ahead) for side in (0.2, 0.1, -0.1, -0.2) for ahead in (0.0, 0.1, 0.2)), 90.0, 13),
)


def home_view_poses(
    home: tuple[float, float, float], poster: tuple[float, float], views: tuple[ViewPlaces, ...] = HOME_VIEWS
) -> np.ndarray:
    """
    Where the robot stands for each snapshot of :data:`HOME_VIEWS` (or ``views``). Poses inside a
    wall are for the caller to drop.

    :param home: home's (x, y, heading), metres and radians
    :param poster: the poster's (x, y)
    :return: (n, 3) poses
    """
    x, y, heading = home
    poses: list[tuple[float, float, float]] = []
    for group in views:
        offsets = np.deg2rad(np.linspace(-group.spread / 2, group.spread / 2, group.n))
        for left, ahead in group.places:
            px = x + ahead * np.cos(heading) - left * np.sin(heading)
            py = y + ahead * np.sin(heading) + left * np.cos(heading)
            facing = np.arctan2(poster[1] - py, poster[0] - px)
            poses.extend((px, py, facing + offset) for offset in offsets)
    return np.array(poses)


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


class HomeTest:
    """
    Home when a view's DeepNRB against the test's own views of home reaches ``threshold``.

    :param threshold: the similarity at which a view is home
    :param views: codes (:meth:`DeepNRBFeatures.codes`) of the test's views of home; ``None``: the
        feature model's goal views (the paper's DeepNRB)
    """

    def __init__(self, threshold: float = PAPER_THRESHOLD, views: np.ndarray | None = None) -> None:
        if not 0 < threshold <= 1:
            raise ValueError(f"threshold={threshold!r} must lie in (0, 1]")
        if views is not None and (views.ndim != 3 or len(views) == 0):
            raise ValueError(f"views must be (J, n_filters, cells) codes of at least one view, got {views.shape}")
        self.threshold = float(threshold)
        self.views = None if views is None else np.asarray(views, dtype=np.float32)

    @classmethod
    def calibrate(
        cls,
        features: DeepNRBFeatures,
        near_misses: np.ndarray,
        home_views: np.ndarray | None = None,
        margin: float = 0.0,
        floor: float = PAPER_THRESHOLD,
    ) -> "HomeTest":
        """
        The lowest threshold at which no near-miss view is home (and never below ``floor``).

        :param features: the fitted features
        :param near_misses: (n, H, W, 3) views from just outside home (:func:`near_miss_poses`)
        :param home_views: (J, H, W, 3) the test's views of home (:func:`home_view_poses`);
            ``None``: the feature model's goal views
        :param margin: added to the highest near-miss similarity
        :param floor: the threshold's least value
        :raises ValueError: when a near miss is as similar to home as no threshold can separate
        """
        test = cls(views=None if home_views is None else features.codes(home_views))
        scores = test.score(features, features.codes(near_misses))
        threshold = max(floor, float(np.nextafter(scores.max(), 2.0)) + margin)
        if threshold > 1.0:
            raise ValueError(
                f"near-miss view {int(scores.argmax())} scores {scores.max():.6f} against home: no threshold "
                f"(margin {margin}) tells it from home; was it taken at home?"
            )
        return cls(threshold, test.views)

    def score(self, features: DeepNRBFeatures, codes: np.ndarray) -> np.ndarray:
        """
        :param features: the feature model the views' codes come from
        :param codes: (N, n_filters, cells) :meth:`DeepNRBFeatures.codes` of the views to test
        :return: (N,) their similarity to home, float64
        :raises ValueError: for a feature model of another shape than the test's views
        """
        if self.views is not None and self.views.shape[1:] != features.goal_codes.shape[1:]:
            raise ValueError(
                f"the home test's views have codes {self.views.shape[1:]}, the feature model "
                f"{features.goal_codes.shape[1:]}: they come from different feature models"
            )
        return features.nrb(codes, self.views).astype(np.float64)  # float32 would round the threshold

    def __call__(self, score: np.ndarray | float) -> np.ndarray:
        """:return: whether each :meth:`score` is home"""
        return np.asarray(score, dtype=np.float64) >= self.threshold

    def is_home(self, features: DeepNRBFeatures, images: np.ndarray) -> np.ndarray:
        """:return: whether each image (N, H, W, 3) is home"""
        return self(self.score(features, features.codes(images)))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, HomeTest):
            return NotImplemented
        same_views = (self.views is None and other.views is None) or (
            self.views is not None and other.views is not None and np.array_equal(self.views, other.views)
        )
        return self.threshold == other.threshold and same_views

    def __repr__(self) -> str:
        views = "goal views" if self.views is None else f"{len(self.views)} views"
        return f"HomeTest(threshold={self.threshold!r}, {views})"

    def save(self, path: str | Path) -> Path:
        """Write the test to one ``.npz`` file (no pickle); :return: the path written"""
        path = Path(path)
        arrays: dict[str, np.ndarray] = {"meta": np.array(json.dumps({"format": _FORMAT, "threshold": self.threshold}))}
        if self.views is not None:
            arrays["views"] = self.views
        with path.open("wb") as file:  # np.savez would add ".npz" to another suffix
            np.savez(file, allow_pickle=False, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> "HomeTest":
        """:raises ValueError: naming the file, for one :meth:`save` did not write"""
        try:
            with np.load(path, allow_pickle=False) as data:
                meta = json.loads(str(data["meta"]))
                if not isinstance(meta, dict) or meta.get("format") != _FORMAT:
                    raise ValueError(f"not a {_FORMAT!r} file")
                views = data["views"] if "views" in data.files else None
            return cls(meta["threshold"], views)
        except (OSError, KeyError, ValueError, TypeError) as error:  # json.JSONDecodeError is a ValueError
            raise ValueError(f"{path}: cannot read a home test ({error})") from error
