"""
Ground truth the agent never sees: path distance to home, and the fewest actions that get there.

Both work on the arena's plain geometry (solid rectangles inflated by the robot's radius), not on
PyBullet, so they are cheap and exact for noise-free motion.
"""

import heapq
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from sb3_selfreflect.envs.actions import FORWARD, TURN_LEFT, TURN_RIGHT
from sb3_selfreflect.envs.homing.arena import ArenaSpec


def interior_rects(spec: ArenaSpec) -> np.ndarray:
    """:return: the solid rectangles that reach inside the arena (the walls are its boundary)"""
    rects, half = spec.solid_rects(), spec.size / 2
    inside = (rects[:, 2] > -half) & (rects[:, 0] < half) & (rects[:, 3] > -half) & (rects[:, 1] < half)
    return rects[inside]


def circle_hits_rects(points: np.ndarray, rects: np.ndarray, radius: float, half_size: float) -> np.ndarray:
    """
    :param points: (n, 2) centres of circles
    :param rects: (m, 4) rectangles (xmin, ymin, xmax, ymax)
    :param radius: circle radius
    :param half_size: half the arena side: circles must stay inside [-half_size, half_size]²
    :return: (n,) whether each circle overlaps a rectangle or leaves the arena
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    outside = (np.abs(points) > half_size - radius).any(axis=1)
    if len(rects) == 0:
        return np.asarray(outside)
    nearest_x = np.clip(points[:, None, 0], rects[None, :, 0], rects[None, :, 2])
    nearest_y = np.clip(points[:, None, 1], rects[None, :, 1], rects[None, :, 3])
    gap = np.hypot(points[:, None, 0] - nearest_x, points[:, None, 1] - nearest_y)
    return np.asarray(outside | (gap < radius).any(axis=1))


@dataclass(frozen=True)
class Motion:
    """
    The noise-free effect of the discrete actions.

    :param forward_step: metres driven by "forward"
    :param turn_angle: radians turned by "left" (+) and "right" (−)
    """

    forward_step: float
    turn_angle: float

    def displacement(self, action: int) -> tuple[float, float]:
        """:return: (metres driven, radians turned) of ``action`` without noise"""
        if action == FORWARD:
            return self.forward_step, 0.0
        return 0.0, self.turn_angle if action == TURN_LEFT else -self.turn_angle


class GeodesicField:
    """
    Shortest free-path distance to home from every cell of a grid over the arena (8-connected
    Dijkstra on cells whose centre keeps the robot clear of every solid block).

    :param spec: the arena
    :param robot_radius: metres
    :param resolution: cell side, metres
    """

    def __init__(self, spec: ArenaSpec, robot_radius: float, resolution: float = 0.025) -> None:
        self.spec, self.resolution = spec, resolution
        half = spec.size / 2
        self.n = int(np.ceil(spec.size / resolution))
        centres = -half + resolution * (np.arange(self.n) + 0.5)
        gx, gy = np.meshgrid(centres, centres, indexing="ij")
        free = ~circle_hits_rects(np.stack([gx.ravel(), gy.ravel()], 1), interior_rects(spec), robot_radius, half)
        self.free = free.reshape(self.n, self.n)
        self.distance = np.full((self.n, self.n), np.inf)
        start = self.cell(spec.home[:2])
        self.distance[start] = 0.0
        queue = [(0.0, start)]
        steps = [(dx, dy, resolution * np.hypot(dx, dy)) for dx in (-1, 0, 1) for dy in (-1, 0, 1) if dx or dy]
        while queue:
            dist, (i, j) = heapq.heappop(queue)
            if dist > self.distance[i, j]:
                continue
            for dx, dy, cost in steps:
                a, b = i + dx, j + dy
                if 0 <= a < self.n and 0 <= b < self.n and self.free[a, b] and dist + cost < self.distance[a, b]:
                    self.distance[a, b] = dist + cost
                    heapq.heappush(queue, (dist + cost, (a, b)))

    def cell(self, xy: tuple[float, float] | np.ndarray) -> tuple[int, int]:
        """:return: the grid index of a point"""
        ij = np.floor((np.asarray(xy, dtype=np.float64) + self.spec.size / 2) / self.resolution).astype(int)
        i, j = np.clip(ij, 0, self.n - 1)
        return int(i), int(j)

    def __call__(self, xy: tuple[float, float] | np.ndarray) -> float:
        """
        :return: path distance to home, metres (plus the straight distance to the cell centre); a
            point in no free cell gets the distance of the nearest free cell around it
        """
        i, j = self.cell(xy)
        if not np.isfinite(self.distance[i, j]):
            window = self.distance[max(i - 3, 0) : i + 4, max(j - 3, 0) : j + 4]
            return float(window.min()) if np.isfinite(window).any() else float("inf")
        return float(self.distance[i, j])


@lru_cache(maxsize=16)
def geodesic_field(spec: ArenaSpec, robot_radius: float) -> GeodesicField:
    """A cached :class:`GeodesicField`: arenas are immutable and often rebuilt with the same spec."""
    return GeodesicField(spec, robot_radius)


def shortest_actions(
    spec: ArenaSpec,
    start: tuple[float, float, float],
    motion: Motion,
    robot_radius: float,
    goal_radius: float,
    heading_tolerance: float | None = None,
    max_depth: int = 200,
    quantum: float = 0.02,
) -> list[int] | None:
    """
    Breadth-first search over the poses the noise-free actions reach (:mod:`sb3_selfreflect.envs.actions`),
    checking each forward move along its whole length. Poses closer than ``quantum`` metres and
    1° are merged; each kept pose is reached exactly by its action sequence.

    :param spec: the arena
    :param start: (x, y, heading)
    :param motion: the actions' effect
    :param robot_radius: metres
    :param goal_radius: success radius around home, metres
    :param heading_tolerance: radians; arriving also needs the heading within it of home's
    :param max_depth: give up beyond this many actions
    :param quantum: pose merging resolution, metres
    :return: the action sequence, or None if home is out of reach
    """
    rects, half = interior_rects(spec), spec.size / 2
    home = np.asarray(spec.home[:2])
    samples = np.linspace(0.0, 1.0, max(2, int(np.ceil(motion.forward_step / (robot_radius / 2))) + 1))[1:]
    poses = np.array([start], dtype=np.float64)

    def arrived(candidates: np.ndarray) -> np.ndarray:
        near = np.hypot(*(candidates[:, :2] - home).T) <= goal_radius
        if heading_tolerance is None:
            return near
        off = np.abs((candidates[:, 2] - spec.home[2] + np.pi) % (2 * np.pi) - np.pi)
        return near & (off <= heading_tolerance)

    if arrived(poses)[0]:
        return []
    n_cells = int(np.ceil(spec.size / quantum)) + 2
    visited = np.zeros(n_cells * n_cells * 360, dtype=bool)
    visited[_keys(poses, quantum, half, n_cells)] = True
    parents: list[tuple[np.ndarray, np.ndarray]] = []  # per depth: (parent index, action)
    for _depth in range(max_depth):
        heading = poses[:, 2]
        ahead = poses.copy()
        ahead[:, 0] += motion.forward_step * np.cos(heading)
        ahead[:, 1] += motion.forward_step * np.sin(heading)
        path = poses[:, None, :2] + (ahead[:, None, :2] - poses[:, None, :2]) * samples[None, :, None]
        blocked = circle_hits_rects(path.reshape(-1, 2), rects, robot_radius, half).reshape(len(poses), -1).any(1)
        left, right = poses.copy(), poses.copy()
        left[:, 2] += motion.turn_angle
        right[:, 2] -= motion.turn_angle
        candidates = np.concatenate([ahead[~blocked], left, right])
        parent = np.concatenate([np.flatnonzero(~blocked), np.arange(len(poses)), np.arange(len(poses))])
        action = np.concatenate(
            [np.full((~blocked).sum(), FORWARD), np.full(len(poses), TURN_LEFT), np.full(len(poses), TURN_RIGHT)]
        )
        keys = _keys(candidates, quantum, half, n_cells)
        _, first = np.unique(keys, return_index=True)
        keep = np.sort(first[~visited[keys[first]]])
        if len(keep) == 0:
            return None
        visited[keys[keep]] = True
        poses, parent, action = candidates[keep], parent[keep], action[keep]
        parents.append((parent, action))
        done = np.flatnonzero(arrived(poses))
        if len(done):
            sequence, index = [], int(done[0])
            for parent_index, actions in reversed(parents):
                sequence.append(int(actions[index]))
                index = int(parent_index[index])
            return sequence[::-1]
    return None


def _keys(poses: np.ndarray, quantum: float, half: float, n_cells: int) -> np.ndarray:
    """Flat indices of poses on a (cell x, cell y, whole degree) grid."""
    degrees = np.round(np.rad2deg(poses[:, 2]) % 360).astype(np.int64) % 360
    cells = np.clip(np.round((poses[:, :2] + half) / quantum).astype(np.int64) + 1, 0, n_cells - 1)
    return (cells[:, 0] * n_cells + cells[:, 1]) * 360 + degrees
