"""Top-down pictures of a world (for rgb_array rendering, videos and plots), drawn with OpenCV."""

from collections.abc import Sequence

import cv2
import numpy as np

Colour = tuple[int, int, int]


class TopDownCanvas:
    """
    An RGB image of a rectangle of the world, with y pointing up.

    :param bounds: (xmin, ymin, xmax, ymax) of the world shown, metres
    :param pixels_per_metre: scale
    :param background: RGB colour of the background
    """

    def __init__(
        self, bounds: tuple[float, float, float, float], pixels_per_metre: float, background: Colour = (235, 235, 230)
    ) -> None:
        self.bounds = bounds
        self.scale = pixels_per_metre
        width = round((bounds[2] - bounds[0]) * pixels_per_metre)
        height = round((bounds[3] - bounds[1]) * pixels_per_metre)
        self.image = np.empty((height, width, 3), np.uint8)
        self.image[:] = background

    def px(self, points: np.ndarray | Sequence) -> np.ndarray:
        """:return: pixel coordinates (column, row) of world points (..., 2)"""
        points = np.asarray(points, dtype=np.float64)
        column = (points[..., 0] - self.bounds[0]) * self.scale
        row = (self.bounds[3] - points[..., 1]) * self.scale
        return np.stack([column, row], axis=-1).round().astype(np.int32)

    def rect(self, xmin: float, ymin: float, xmax: float, ymax: float, colour: Colour, thickness: int = -1) -> None:
        """Draw an axis-aligned rectangle (``thickness=-1``: filled)."""
        (c0, r0), (c1, r1) = self.px([(xmin, ymax), (xmax, ymin)])
        cv2.rectangle(self.image, (int(c0), int(r0)), (int(c1), int(r1)), colour, thickness)

    def polygon(self, points: np.ndarray | Sequence, colour: Colour, filled: bool = True, thickness: int = 1) -> None:
        """Draw a polygon."""
        pts = self.px(points).reshape(-1, 1, 2)
        if filled:
            cv2.fillPoly(self.image, [pts], colour, lineType=cv2.LINE_AA)
        else:
            cv2.polylines(self.image, [pts], True, colour, thickness, lineType=cv2.LINE_AA)

    def circle(self, center: Sequence[float], radius: float, colour: Colour, thickness: int = -1) -> None:
        """Draw a circle of a radius in metres."""
        c, r = self.px(center)
        cv2.circle(self.image, (int(c), int(r)), max(1, round(radius * self.scale)), colour, thickness, cv2.LINE_AA)

    def line(self, start: Sequence[float], end: Sequence[float], colour: Colour, thickness: int = 1) -> None:
        """Draw a segment."""
        (c0, r0), (c1, r1) = self.px([start, end])
        cv2.line(self.image, (int(c0), int(r0)), (int(c1), int(r1)), colour, thickness, cv2.LINE_AA)

    def path(self, points: np.ndarray | Sequence, colour: Colour, thickness: int = 2) -> None:
        """Draw an open polyline through world points."""
        if len(points) >= 2:
            cv2.polylines(self.image, [self.px(points).reshape(-1, 1, 2)], False, colour, thickness, cv2.LINE_AA)

    def robot(self, pose: Sequence[float], half_length: float, half_width: float, colour: Colour) -> None:
        """Draw a robot as a rotated rectangle with a heading tick."""
        x, y, heading = pose
        c, s = np.cos(heading), np.sin(heading)
        corners = np.array([(half_length, half_width), (-half_length, half_width), (-half_length, -half_width)])
        corners = np.vstack([corners, (half_length, -half_width)])
        world = np.stack([x + corners[:, 0] * c - corners[:, 1] * s, y + corners[:, 0] * s + corners[:, 1] * c], 1)
        self.polygon(world, colour)
        self.line((x, y), (x + 1.6 * half_length * c, y + 1.6 * half_length * s), (20, 20, 20), 2)
