"""
Maps of the sonar-car world: walls (thick segments), sand (polygons), start and target. Built-in
maps, seeded random maps, and user maps drawn as YAML/JSON or as a PNG picture.
"""

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

BUILTIN_MAPS: tuple[str, ...] = ("open", "obstacles", "corridor", "u_trap")
GRID = 0.05  # metres per cell of the rasters (sand lookup, connectivity)


@dataclass(frozen=True)
class CarMap:
    """
    :param size: (width, height) of the rectangle, metres; x east, y north, origin bottom-left
    :param walls: (n, 5) segments (x1, y1, x2, y2, thickness), metres; the border is added
    :param sand: polygons, each (k, 2) metres
    :param start: (x, y, heading in radians)
    :param target: (x, y)
    :param name: where it came from
    """

    size: tuple[float, float]
    walls: tuple[tuple[float, float, float, float, float], ...]
    sand: tuple[tuple[tuple[float, float], ...], ...]
    start: tuple[float, float, float]
    target: tuple[float, float]
    name: str = "map"

    def wall_boxes(self) -> list[tuple[float, float, float, float, float]]:
        """:return: every wall, border included, as a box (centre x, centre y, half length, half width, angle)"""
        w, h = self.size
        t = 0.1
        border = [(0, -t / 2, w, -t / 2, t), (0, h + t / 2, w, h + t / 2, t), (-t / 2, 0, -t / 2, h, t)]
        border.append((w + t / 2, 0, w + t / 2, h, t))
        boxes = []
        for x1, y1, x2, y2, thickness in [*border, *self.walls]:
            length = float(np.hypot(x2 - x1, y2 - y1))
            boxes.append(
                (
                    (x1 + x2) / 2,
                    (y1 + y2) / 2,
                    length / 2 + thickness / 2,
                    thickness / 2,
                    float(np.arctan2(y2 - y1, x2 - x1)),
                )
            )
        return boxes

    def raster(self, walls: bool, inflate: float = 0.0) -> np.ndarray:
        """
        Cell ``(row, column)`` covers x ∈ [column, column + 1) · ``GRID``, y ∈ [row, row + 1) · ``GRID``.
        A sand cell is one whose centre lies inside a sand polygon (even-odd rule), so a patch's
        cells are where the car is on it, to half a cell, on every side alike. The walls are drawn
        conservatively, as the cells their outline (corners rounded to the grid) covers, so that no
        thin wall falls between cell centres and a gap the rounding closes is not driven through.

        :param walls: rasterise the walls (else the sand)
        :param inflate: grow walls by this many metres
        :return: boolean grid (rows along y, columns along x), ``GRID`` metres a cell
        """
        columns, rows = (int(np.ceil(s / GRID)) for s in self.size)
        if not walls:
            return _sand_cells(self.sand, rows, columns)
        image = np.zeros((rows, columns), np.uint8)
        for cx, cy, half_length, half_width, angle in self.wall_boxes():
            corners = _box_corners(cx, cy, half_length + inflate, half_width + inflate, angle)
            cv2.fillPoly(image, [np.round(corners / GRID).astype(np.int32)], 1)
        return image.astype(bool)

    def connected(self, clearance: float) -> bool:
        """Whether a body of radius ``clearance`` can travel from start to target (4-connected grid cells)."""
        free = ~self.raster(walls=True, inflate=clearance)
        rows, columns = free.shape
        start, goal = (
            (min(int(y / GRID), rows - 1), min(int(x / GRID), columns - 1)) for x, y in (self.start[:2], self.target)
        )
        if not (free[start] and free[goal]):
            return False
        _, labels = cv2.connectedComponents(free.astype(np.uint8), connectivity=4)
        return bool(labels[start] == labels[goal])

    def problems(self, clearance: float) -> list[str]:
        """
        What keeps a car of radius ``clearance`` from driving this map (empty when nothing does): a
        start or target in a wall or closer to one than ``clearance``, or no way between them.
        """
        inflated = self.raster(walls=True, inflate=clearance)
        found = [
            f"the {name} ({point[0]:.2f}, {point[1]:.2f}) m is inside a wall or closer to one than the car's "
            f"radius ({clearance:.2f} m)"
            for name, point in (("start", self.start), ("target", self.target))
            if inflated[_cell(point, self)]
        ]
        if not found and not self.connected(clearance):
            found.append(
                "the target cannot be reached: walls close every way from the start "
                f"for a car {2 * clearance:.2f} m wide"
            )
        return found


def _sand_cells(polygons: tuple[tuple[tuple[float, float], ...], ...], rows: int, columns: int) -> np.ndarray:
    """:return: (rows, columns) whether each cell's centre lies inside one of ``polygons`` (even-odd rule)"""
    cells = np.zeros((rows, columns), bool)
    for polygon in polygons:
        corners = np.asarray(polygon, dtype=np.float64)
        low = np.clip(np.floor(corners.min(axis=0) / GRID).astype(int), 0, None)
        high = np.minimum(np.ceil(corners.max(axis=0) / GRID).astype(int), (columns, rows))
        x = (np.arange(low[0], high[0]) + 0.5)[None, :] * GRID
        y = (np.arange(low[1], high[1]) + 0.5)[:, None] * GRID
        inside = np.zeros((len(y), x.shape[1]), bool)
        for (x1, y1), (x2, y2) in zip(corners, np.roll(corners, -1, axis=0)):
            if y1 == y2:  # a horizontal edge crosses no horizontal ray
                continue
            crosses = (y1 > y) != (y2 > y)
            inside ^= crosses & (x < x1 + (y - y1) * (x2 - x1) / (y2 - y1))
        cells[low[1] : high[1], low[0] : high[0]] |= inside
    return cells


def _box_corners(cx: float, cy: float, hl: float, hw: float, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    local = np.array([(hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw)])
    return np.stack([cx + local[:, 0] * c - local[:, 1] * s, cy + local[:, 0] * s + local[:, 1] * c], 1)


def builtin_map(name: str) -> CarMap:
    """
    :param name: ``"open"``, ``"obstacles"``, ``"corridor"`` or ``"u_trap"`` (the article's Fig. 9:
        a U open away from the car, the target behind its bottom)
    """
    size = (8.0, 6.0)
    start, target = (1.0, 3.0, 0.0), (7.0, 3.0)
    if name == "open":
        return CarMap(size, (), (), start, target, name)
    walls: tuple[tuple[float, float, float, float, float], ...]
    if name == "obstacles":
        walls = ((3.0, 2.2, 3.0, 3.8, 0.15), (5.0, 0.8, 5.0, 2.4, 0.15), (5.0, 3.6, 5.0, 5.2, 0.15))
        sand = (((3.8, 4.2), (4.6, 4.2), (4.6, 5.6), (3.8, 5.6)), ((3.8, 0.4), (4.6, 0.4), (4.6, 1.6), (3.8, 1.6)))
        return CarMap(size, walls, sand, start, target, name)
    if name == "corridor":
        walls = ((2.0, 2.3, 6.5, 2.3, 0.15), (2.0, 3.7, 6.5, 3.7, 0.15))
        sand = (((2.0, 0.0), (6.5, 0.0), (6.5, 1.2), (2.0, 1.2)), ((2.0, 4.8), (6.5, 4.8), (6.5, 6.0), (2.0, 6.0)))
        return CarMap(size, walls, sand, start, target, name)
    if name == "u_trap":
        walls = ((4.5, 1.6, 4.5, 4.4, 0.15), (2.8, 1.6, 4.5, 1.6, 0.15), (2.8, 4.4, 4.5, 4.4, 0.15))
        return CarMap(size, walls, (), start, (5.5, 3.0), name)
    raise ValueError(
        f"map={name!r} is unknown; expected one of {BUILTIN_MAPS}, 'random', 'random_u_trap', "
        "or a .yaml/.json/.png file"
    )


def random_map(seed: int, clearance: float = 0.25) -> CarMap:
    """
    A random map: a few walls and sand patches, start and target on opposite sides, always
    connected for a body of radius ``clearance``.

    :param seed: seed of the generator
    :param clearance: radius the passage must admit, metres
    """
    rng = np.random.default_rng(seed)
    size = (8.0, 6.0)
    for _ in range(1000):
        start = (rng.uniform(0.6, 1.6), rng.uniform(0.8, 5.2), rng.uniform(-np.pi / 3, np.pi / 3))
        target = (rng.uniform(6.4, 7.4), rng.uniform(0.8, 5.2))
        walls = []
        for _ in range(rng.integers(1, 5)):
            x, y = rng.uniform(2.4, 5.6), rng.uniform(0.5, 5.5)
            length, angle = rng.uniform(0.8, 2.4), rng.uniform(0, np.pi)
            dx, dy = length / 2 * np.cos(angle), length / 2 * np.sin(angle)
            walls.append((x - dx, y - dy, x + dx, y + dy, 0.15))
        sand = []
        for _ in range(rng.integers(0, 3)):
            x, y, w, h = rng.uniform(2.2, 5.4), rng.uniform(0.2, 4.8), rng.uniform(0.4, 1.2), rng.uniform(0.4, 1.2)
            sand.append(((x, y), (x + w, y), (x + w, y + h), (x, y + h)))
        candidate = CarMap(size, tuple(walls), tuple(sand), start, target, f"random:{seed}")
        if candidate.connected(clearance) and not candidate.raster(walls=False)[_cell(target, candidate)]:
            return candidate
    raise RuntimeError(f"no connected random map found for seed {seed}")


@dataclass(frozen=True)
class UTrap:
    """
    Where a U-trap map's U lies: its bottom's midpoint, the unit axis from the opening to the
    bottom, its depth and inner width (metres).
    """

    bottom: tuple[float, float]
    axis: tuple[float, float]
    depth: float
    width: float

    def local(self, point: tuple[float, ...]) -> tuple[float, float]:
        """``point`` in the U's frame: (along the axis from the bottom, across it)."""
        dx, dy = point[0] - self.bottom[0], point[1] - self.bottom[1]
        ax, ay = self.axis
        return dx * ax + dy * ay, -dx * ay + dy * ax


def u_trap_map(seed: int, clearance: float = 0.25, other_walls: bool = True, depth_scale: float = 1.0) -> CarMap:
    """
    A random U-trap: a U of random depth, width, position and orientation, open toward the start,
    with the target behind its bottom, so the straight line from the start runs into the bottom
    and the way round leads back out of the U; optionally up to two other walls. Always connected
    for a body of radius ``clearance``. The U's geometry is :func:`u_trap_of`.

    :param seed: seed of the generator (the same seed, the same map)
    :param clearance: radius the way round must admit, metres
    :param other_walls: add 0–2 random walls away from the U
    :param depth_scale: multiplies the drawn depth (1.2–2.2 m), in (0, 1]: a shallower U from the same
        draw, for a curriculum; 1 gives the family's map of ``seed``
    """
    if not 0 < depth_scale <= 1:
        raise ValueError(f"depth_scale={depth_scale!r} must lie in (0, 1]")
    rng = np.random.default_rng(seed)
    size = (8.0, 6.0)
    thickness = 0.15
    for _ in range(1000):
        angle = rng.uniform(-np.pi, np.pi)
        axis = np.array([np.cos(angle), np.sin(angle)])
        across = np.array([-axis[1], axis[0]])
        depth, width = depth_scale * rng.uniform(1.2, 2.2), rng.uniform(1.2, 2.4)
        behind, before = rng.uniform(0.5, 1.0), rng.uniform(0.8, 1.8)
        bottom = np.array([rng.uniform(0.5, size[0] - 0.5), rng.uniform(0.5, size[1] - 0.5)])
        target = bottom + behind * axis
        # The start faces the opening, off the axis by less than a third of the inner width.
        start = bottom - (depth + before) * axis + rng.uniform(-width / 3, width / 3) * across
        opening = bottom - depth * axis
        corners = [bottom + side * width / 2 * across for side in (-1, 1)]
        corners += [opening + side * width / 2 * across for side in (-1, 1)]
        inside = all(0.5 <= q[0] <= size[0] - 0.5 and 0.5 <= q[1] <= size[1] - 0.5 for q in [*corners, start, target])
        if not inside:
            continue
        heading = float(np.arctan2(*(target - start)[::-1]) + rng.uniform(-np.pi / 6, np.pi / 6))
        # The bottom, then the two arms from its ends to the opening (u_trap_of reads them in this order).
        walls: list[tuple[float, float, float, float, float]] = [
            (float(a[0]), float(a[1]), float(b[0]), float(b[1]), thickness)
            for a, b in ((corners[0], corners[1]), (corners[0], corners[2]), (corners[1], corners[3]))
        ]
        for _ in range(rng.integers(0, 3) if other_walls else 0):
            x, y = rng.uniform(0.5, size[0] - 0.5), rng.uniform(0.5, size[1] - 0.5)
            if np.hypot(*(np.array([x, y]) - (bottom + opening) / 2)) < depth + width:
                continue  # keep the other walls clear of the U and its mouth
            length, direction = rng.uniform(0.8, 2.0), rng.uniform(0, np.pi)
            dx, dy = length / 2 * np.cos(direction), length / 2 * np.sin(direction)
            walls.append((x - dx, y - dy, x + dx, y + dy, thickness))
        pose = (float(start[0]), float(start[1]), heading)
        candidate = CarMap(size, tuple(walls), (), pose, (float(target[0]), float(target[1])), f"u_trap:{seed}")
        if candidate.connected(clearance) and _blocked(candidate, clearance):
            return candidate
    raise RuntimeError(f"no U-trap map found for seed {seed}")


def u_trap_of(car_map: CarMap) -> UTrap:
    """The U of a :func:`u_trap_map` map (its first three walls: bottom, then the two arms)."""
    (bx1, by1, bx2, by2, _), (_, _, ox1, oy1, _) = car_map.walls[0], car_map.walls[1]
    bottom = ((bx1 + bx2) / 2, (by1 + by2) / 2)
    depth_vector = np.array([bx1 - ox1, by1 - oy1])
    depth = float(np.hypot(*depth_vector))
    axis = depth_vector / depth
    return UTrap(bottom, (float(axis[0]), float(axis[1])), depth, float(np.hypot(bx2 - bx1, by2 - by1)))


def _blocked(car_map: CarMap, clearance: float) -> bool:
    """Whether the straight line from start to target crosses a wall (inflated by ``clearance``)."""
    walls = car_map.raster(walls=True, inflate=clearance)
    (x0, y0), (x1, y1) = car_map.start[:2], car_map.target
    points = np.linspace(0.0, 1.0, 400)
    return any(walls[_cell((x0 + t * (x1 - x0), y0 + t * (y1 - y0)), car_map)] for t in points)


def _cell(point: tuple[float, ...], car_map: CarMap) -> tuple[int, int]:
    rows, columns = (int(np.ceil(s / GRID)) for s in car_map.size[::-1])
    return min(int(point[1] / GRID), rows - 1), min(int(point[0] / GRID), columns - 1)


# Limits a map file is checked against before the work that could exhaust the machine: its bytes
# before reading, a PNG's declared pixels before decoding, and its walls and sand before any world
# is built on them (each wall is a PyBullet body; a picture of one-pixel stripes has tens of thousands).
MAX_MAP_BYTES = 4 * 1024 * 1024
MAX_PNG_PIXELS = 2000 * 2000
MAX_MAP_PARTS = 4000
MAP_SUFFIXES: tuple[str, ...] = (".png", ".yaml", ".yml", ".json")
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def load_map(
    path: str | Path, sand_colour: tuple[int, int, int] = (230, 200, 60), pixels_per_metre: float = 50.0
) -> CarMap:
    """
    A user map from a file (see :func:`parse_map` for the formats).

    :raises ValueError: naming the file and what is wrong with it
    """
    path = Path(path)
    car_map = parse_map(read_map_file(path), path.suffix, f"map file {path}", sand_colour, pixels_per_metre)
    return replace(car_map, name=str(path))


def read_map_file(path: str | Path) -> bytes:
    """
    The bytes of a map file, its type, kind and size checked before it is read.

    :raises ValueError: naming the file, for an unknown type, a missing file, one that is not a
        regular file, or one larger than :data:`MAX_MAP_BYTES`
    """
    path = Path(path)
    if path.suffix.lower() not in MAP_SUFFIXES:
        raise ValueError(f"map file {path}: unknown type {path.suffix!r}; use .yaml, .yml, .json or .png")
    if not path.exists():
        raise ValueError(f"map file {path}: does not exist")
    if not path.is_file():
        raise ValueError(f"map file {path}: not a regular file")
    if path.stat().st_size > MAX_MAP_BYTES:
        raise ValueError(f"map file {path}: larger than {MAX_MAP_BYTES} bytes")
    return path.read_bytes()


def parse_map(
    data: bytes,
    suffix: str,
    name: str = "the map",
    sand_colour: tuple[int, int, int] = (230, 200, 60),
    pixels_per_metre: float = 50.0,
) -> CarMap:
    """
    A user map from the bytes of a file of type ``suffix``:

    - ``.yaml``/``.yml``/``.json``: ``size: [w, h]``, ``walls: [[x1, y1, x2, y2], ...]`` (or with a
      5th number, the thickness), ``sand: [[[x, y], ...], ...]``, ``start: [x, y, heading_degrees]``,
      ``target: [x, y]``, in metres, every number finite.
    - ``.png``: dark pixels (all channels < 80) are walls, pixels within 40 of ``sand_colour`` are
      sand, the green (0, 255, 0) pixel is the start (facing east), the red (255, 0, 0) one the
      target; ``pixels_per_metre`` sets the scale (bottom row is y = 0). At most
      :data:`MAX_PNG_PIXELS` pixels, read from the header before decoding.

    Either holds at most :data:`MAX_MAP_PARTS` walls and sand polygons (a picture's walls and sand are
    its horizontal runs of wall and sand pixels). Errors name the problem and where, never the
    file's content.

    :param name: how errors name the map
    :raises ValueError: ``name``, then what is wrong
    """
    if len(data) > MAX_MAP_BYTES:
        raise ValueError(f"{name}: larger than {MAX_MAP_BYTES} bytes")
    kind = suffix.lower()
    if kind == ".png":
        car_map = _parse_png(data, name, sand_colour, pixels_per_metre)
    elif kind in MAP_SUFFIXES:
        try:
            text = data.decode("utf-8")
            parsed = json.loads(text) if kind == ".json" else yaml.safe_load(text)
        except UnicodeDecodeError as error:
            raise ValueError(f"{name}: not valid {kind[1:].upper()}: not UTF-8 text") from error
        except json.JSONDecodeError as error:
            raise ValueError(f"{name}: not valid JSON (line {error.lineno}, column {error.colno})") from error
        except yaml.YAMLError as error:
            mark = getattr(error, "problem_mark", None)
            where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
            raise ValueError(f"{name}: not valid YAML{where}") from error
        car_map = _from_dict(parsed, name)
    else:
        raise ValueError(f"{name}: unknown type {suffix!r}; use .yaml, .yml, .json or .png")
    return car_map


def png_size(data: bytes) -> tuple[int, int]:
    """
    :return: (width, height) a PNG declares in its header, without decoding it
    :raises ValueError: when ``data`` does not begin as a PNG
    """
    if len(data) < 24 or not data.startswith(_PNG_SIGNATURE) or data[12:16] != b"IHDR":
        raise ValueError("not a PNG picture")
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def _from_dict(data: Any, name: str) -> CarMap:
    def fail(problem: str) -> ValueError:
        return ValueError(f"{name}: {problem}")

    keys = ("size", "walls", "sand", "start", "target")
    if not isinstance(data, dict):
        raise fail("expected a mapping with size, walls, sand, start, target")
    unknown = [key for key in data if key not in keys]
    if unknown:
        raise fail(f"{len(unknown)} unknown key(s); expected only size, walls, sand, start, target")
    for key in ("size", "start", "target"):
        if key not in data:
            raise fail(f"missing {key!r}")

    def numbers(value: Any, where: str, count: tuple[int, ...]) -> list[float]:
        try:
            found = [float(v) for v in value]
        except (TypeError, ValueError) as error:
            raise fail(f"malformed numbers in {where}") from error
        if len(found) not in count:
            raise fail(f"{where} has {len(found)} numbers; expected {' or '.join(str(c) for c in count)}")
        if not all(np.isfinite(found)):
            raise fail(f"{where} holds a number that is not finite")
        return found

    if not isinstance(data.get("walls") or [], list) or not isinstance(data.get("sand") or [], list):
        raise fail("walls and sand must be lists")
    if len(data.get("walls") or []) + len(data.get("sand") or []) > MAX_MAP_PARTS:
        raise fail(f"more than {MAX_MAP_PARTS} walls and sand patches")
    width, height = numbers(data["size"], "size", (2,))
    walls = []
    for i, wall in enumerate(data.get("walls") or []):
        x1, y1, x2, y2, *thickness = numbers(wall, f"wall {i}", (4, 5))
        walls.append((x1, y1, x2, y2, thickness[0] if thickness else 0.15))
    sand = []
    for i, polygon in enumerate(data.get("sand") or []):
        if not isinstance(polygon, list):
            raise fail(f"sand polygon {i} is not a list of points")
        points = tuple(tuple(numbers(p, f"sand polygon {i}", (2,))) for p in polygon)
        if len(points) < 3:
            raise fail(f"sand polygon {i} has {len(points)} points; at least 3 are needed")
        sand.append(points)
    sx, sy, heading = numbers(data["start"], "start", (3,))
    tx, ty = numbers(data["target"], "target", (2,))
    if width <= 0 or height <= 0:
        raise fail(f"size must be positive, got {width} x {height}")
    for what, (x, y) in (("start", (sx, sy)), ("target", (tx, ty))):
        if not (0 < x < width and 0 < y < height):
            raise fail(f"{what} ({x}, {y}) is outside the {width} x {height} map")
    return CarMap((width, height), tuple(walls), tuple(sand), (sx, sy, np.deg2rad(heading)), (tx, ty), name)  # type: ignore[arg-type]


def _parse_png(data: bytes, name: str, sand_colour: tuple[int, int, int], pixels_per_metre: float) -> CarMap:
    try:
        width, height = png_size(data)
    except ValueError as error:
        raise ValueError(f"{name}: {error}") from error
    if width * height > MAX_PNG_PIXELS or min(width, height) < 1:
        raise ValueError(f"{name}: the picture declares {width} x {height} pixels; at most {MAX_PNG_PIXELS} in all")
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"{name}: not a readable PNG image")
    rgb = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)[::-1].astype(int)  # row 0 = y 0
    rows, columns = rgb.shape[:2]
    scale = 1.0 / pixels_per_metre
    dark = np.asarray((rgb < 80).all(axis=2))
    sandy = np.asarray((np.abs(rgb - np.array(sand_colour)) <= 40).all(axis=2))
    marks = {}
    for what, colour in (("start", (0, 255, 0)), ("target", (255, 0, 0))):
        where = np.argwhere((np.abs(rgb - np.array(colour)) <= 30).all(axis=2))
        if len(where) == 0:
            raise ValueError(f"{name}: no {what} pixel (colour {colour}) found")
        r, c = where.mean(axis=0)
        marks[what] = ((c + 0.5) * scale, (r + 0.5) * scale)
    wall_runs, sand_runs = _row_runs(dark), _row_runs(sandy)
    if len(wall_runs) + len(sand_runs) > MAX_MAP_PARTS:
        raise ValueError(
            f"{name}: {len(wall_runs) + len(sand_runs)} runs of wall and sand pixels; at most {MAX_MAP_PARTS}"
        )
    walls = [(c0 * scale, (r + 0.5) * scale, (c1 + 1) * scale, (r + 0.5) * scale, scale) for r, c0, c1 in wall_runs]
    sand = [
        (
            (c0 * scale, r * scale),
            ((c1 + 1) * scale, r * scale),
            ((c1 + 1) * scale, (r + 1) * scale),
            (c0 * scale, (r + 1) * scale),
        )
        for r, c0, c1 in sand_runs
    ]
    start = (*marks["start"], 0.0)
    return CarMap((columns * scale, rows * scale), tuple(walls), tuple(sand), start, marks["target"], name)


def _row_runs(mask: np.ndarray) -> list[tuple[int, int, int]]:
    """Horizontal runs of True: (row, first column, last column)."""
    runs: list[tuple[int, int, int]] = []
    for r, row in enumerate(mask):
        padded = np.concatenate([[False], row, [False]])
        changes = np.flatnonzero(padded[1:] != padded[:-1])
        runs.extend((r, int(a), int(b) - 1) for a, b in zip(changes[::2], changes[1::2]))
    return runs


def encode_png(
    car_map: CarMap, sand_colour: tuple[int, int, int] = (230, 200, 60), pixels_per_metre: float = 50.0
) -> bytes:
    """
    Draw a map as the PNG :func:`parse_map` reads (walls dark, sand coloured, start green, target red).

    :return: the PNG file's bytes
    """
    columns, rows = (round(s * pixels_per_metre) for s in car_map.size)
    image = np.full((rows, columns, 3), 255, np.uint8)
    for polygon in car_map.sand:
        cv2.fillPoly(image, [np.round(np.array(polygon) * pixels_per_metre).astype(np.int32)], sand_colour)
    for x1, y1, x2, y2, thickness in car_map.walls:
        corners = _box_corners(
            (x1 + x2) / 2, (y1 + y2) / 2, np.hypot(x2 - x1, y2 - y1) / 2, thickness / 2, np.arctan2(y2 - y1, x2 - x1)
        )
        cv2.fillPoly(image, [np.round(corners * pixels_per_metre).astype(np.int32)], (0, 0, 0))
    for point, colour in ((car_map.start[:2], (0, 255, 0)), (car_map.target, (255, 0, 0))):
        c, r = (int(v * pixels_per_metre) for v in point)
        image[r, c] = colour
    ok, png = cv2.imencode(".png", cv2.cvtColor(image[::-1], cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return png.tobytes()


def save_png(
    car_map: CarMap,
    path: str | Path,
    sand_colour: tuple[int, int, int] = (230, 200, 60),
    pixels_per_metre: float = 50.0,
) -> Path:
    """
    Write :func:`encode_png`'s picture of a map to ``path``.

    :return: the path written
    """
    path = Path(path)
    path.write_bytes(encode_png(car_map, sand_colour, pixels_per_metre))
    return path
