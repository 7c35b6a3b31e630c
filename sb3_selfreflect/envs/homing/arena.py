"""The homing arena: its layout as plain geometry, and how to build it in a PyBullet client."""

import colorsys
from dataclasses import dataclass, field

import numpy as np
import pybullet as p
from pybullet_utils.bullet_client import BulletClient

LAYOUTS: tuple[str, ...] = ("barrier", "block", "open", "zigzag")
TEXTURES: tuple[str, ...] = ("panels", "plain")


@dataclass(frozen=True)
class Block:
    """
    An upright box standing on the floor.

    :param center: (x, y) of its centre, metres
    :param half: (half length along x, half length along y), metres
    :param height: metres
    :param rgba: colour
    :param solid: collides with the robot (a wall poster or a floor mark does not)
    :param z0: height of its bottom above the floor
    """

    center: tuple[float, float]
    half: tuple[float, float]
    height: float
    rgba: tuple[float, float, float, float]
    solid: bool = True
    z0: float = 0.0


@dataclass(frozen=True)
class ArenaSpec:
    """
    Everything about an arena that the simulation, the planner and the drawings need.

    :param size: side of the square arena, metres (centred on the origin)
    :param blocks: walls, barrier, landmarks, posters
    :param start: nominal start pose (x, y, heading in radians)
    :param home: home pose (x, y, heading): where the goal views are taken, facing the home poster
    :param barriers: indices into ``blocks`` of the barrier segments (for drawing)
    :param floor_rgba: colour of the floor
    """

    size: float
    blocks: tuple[Block, ...]
    start: tuple[float, float, float]
    home: tuple[float, float, float]
    barriers: tuple[int, ...] = field(default_factory=tuple)
    floor_rgba: tuple[float, float, float, float] = (0.62, 0.6, 0.55, 1.0)

    def solid_rects(self) -> np.ndarray:
        """:return: (n, 4) array of the solid blocks as (xmin, ymin, xmax, ymax)"""
        rects = [
            (b.center[0] - b.half[0], b.center[1] - b.half[1], b.center[0] + b.half[0], b.center[1] + b.half[1])
            for b in self.blocks
            if b.solid
        ]
        return np.array(rects, dtype=np.float64).reshape(-1, 4)


def _wall_colours(texture: str, rng: np.random.Generator, n_panels: int) -> list[list[tuple]]:
    """Each wall a hue of its own; with ``panels`` its panels alternate in shade, like wallpaper."""
    hues = rng.permutation([0.0, 0.15, 0.33, 0.6])
    walls = []
    for hue in hues:
        shades = [0.75 if (i % 2 == 0 or texture == "plain") else 0.45 for i in range(n_panels)]
        if texture == "panels":
            shades = [s + 0.15 * rng.uniform(-1, 1) for s in shades]
        walls.append([(*colorsys.hsv_to_rgb(hue, 0.55, v), 1.0) for v in shades])
    return walls


def make_arena(
    *,
    layout: str,
    size: float,
    barrier_gap: float,
    texture: str,
    palette_seed: int,
    barrier_height: float,
    wall_height: float = 0.3,
) -> ArenaSpec:
    """
    Build the geometry of one of the built-in arenas (``VisualHomingEnv`` holds the defaults).

    :param layout: ``"barrier"`` (a barrier between start and home, passable at one end),
        ``"block"`` (a short barrier right between start and home, passable at both ends),
        ``"open"`` (no barrier) or ``"zigzag"`` (two barriers, passable at opposite ends)
    :param size: side of the square arena, metres, at least 1.6
    :param barrier_gap: width of the free passage at the end of a barrier, metres (for
        ``"block"``: its length is ``size`` − 2 × gap)
    :param texture: ``"panels"`` (walls of shaded panels, views differ along a wall) or ``"plain"``
        (one colour per wall)
    :param palette_seed: which wall gets which colour, and the panel shades
    :param wall_height: metres
    :param barrier_height: metres (the camera is at 0.11 m: a lower barrier lets it see home)
    :return: the arena
    """
    if layout not in LAYOUTS:
        raise ValueError(f"layout={layout!r} is unknown; expected one of {LAYOUTS}")
    if texture not in TEXTURES:
        raise ValueError(f"texture={texture!r} is unknown; expected one of {TEXTURES}")
    if not size >= 1.6:
        raise ValueError(f"size={size!r} must be at least 1.6 m (the robot needs room to pass the barrier)")
    widest = size - 0.3 if layout == "barrier" else size / 2
    if layout != "open" and not 0.35 <= barrier_gap <= widest:  # the open arena has no barrier
        raise ValueError(f"barrier_gap={barrier_gap!r} must lie in [0.35, {widest:g}] metres for layout={layout!r}")
    for name, value in (("wall_height", wall_height), ("barrier_height", barrier_height)):
        if not value > 0:
            raise ValueError(f"{name}={value!r} must be > 0")
    rng = np.random.default_rng(palette_seed)
    half, thick = size / 2, 0.025
    n_panels = max(1, round(size / 0.3))
    panel = size / n_panels
    colours = _wall_colours(texture, rng, n_panels)
    blocks: list[Block] = []
    for wall, rgba_list in enumerate(colours):
        for i, rgba in enumerate(rgba_list):
            along = -half + panel * (i + 0.5)
            if wall == 0:  # north
                blocks.append(Block((along, half + thick), (panel / 2, thick), wall_height, rgba))
            elif wall == 1:  # east
                blocks.append(Block((half + thick, along), (thick, panel / 2), wall_height, rgba))
            elif wall == 2:  # south
                blocks.append(Block((along, -half - thick), (panel / 2, thick), wall_height, rgba))
            else:  # west
                blocks.append(Block((-half - thick, along), (thick, panel / 2), wall_height, rgba))

    # Home stays 0.43 m from the poster's wall whatever the size: closer, its views show nothing
    # but the poster's stripes, and close-ups of panelled walls pass for it (1.6 m arena: 4 % of
    # views elsewhere scored DeepNRB >= 0.97).
    home = (-0.3 * size, half - 0.432, np.pi / 2)
    start = (-0.3 * size, -0.33 * size, np.pi / 2)
    barriers: list[int] = []
    length = size - barrier_gap
    if layout == "barrier":
        segments = [(-half, -0.04 * size)]
    elif layout == "block":
        length = size - 2 * barrier_gap
        segments = [(home[0] - length / 2, -0.04 * size)]
    elif layout == "zigzag":
        segments = [(-half, -0.14 * size), (half - length, 0.12 * size)]
    else:
        segments = []
    for x0, y in segments:
        # Striped, so that the views along the barrier differ too.
        n = max(1, round(length / 0.25))
        for i in range(n):
            shade = 0.92 if i % 2 == 0 else 0.62
            barriers.append(len(blocks))
            x = x0 + length / n * (i + 0.5)
            rgba = (shade, shade, 0.95 * shade + 0.05, 1.0)
            blocks.append(Block((x, y), (length / n / 2, 0.03), barrier_height, rgba))

    # Landmarks: distinct solid shapes near the corners, so that views differ by place.
    corner = half - 0.12
    for (x, y), rgba in zip(
        [(corner, corner), (-corner, -corner), (corner, -corner), (-corner, corner)],
        [(0.95, 0.85, 0.1, 1.0), (0.1, 0.2, 0.7, 1.0), (0.75, 0.15, 0.6, 1.0), (0.1, 0.55, 0.3, 1.0)],
    ):
        blocks.append(Block((x, y), (0.06, 0.06), 0.25 + 0.1 * rng.uniform(), rgba))
    # Home: a wide striped poster on the north wall in front of it and a mat on the floor, neither
    # solid, so that views of home look like nothing else in the arena.
    stripe = 0.06
    for i in range(9):
        rgba = (0.9, 0.05, 0.05, 1.0) if i % 2 == 0 else (1.0, 1.0, 1.0, 1.0)
        x = home[0] + (i - 4) * stripe
        blocks.append(Block((x, half - 0.005), (stripe / 2, 0.004), 0.22, rgba, solid=False, z0=0.03))
    blocks.append(Block(home[:2], (0.2, 0.2), 0.002, (0.15, 0.15, 0.2, 1.0), solid=False))
    return ArenaSpec(size=size, blocks=tuple(blocks), start=start, home=home, barriers=tuple(barriers))


def build_arena(client: BulletClient, spec: ArenaSpec) -> list[int]:
    """
    Create the floor and every block as static bodies in ``client``.

    :param client: the PyBullet client (DIRECT mode)
    :param spec: the arena
    :return: body ids of the solid blocks (the floor is visual only: it never makes contacts)
    """
    half = spec.size / 2 + 0.05
    floor_visual = client.createVisualShape(p.GEOM_BOX, halfExtents=[half, half, 0.005], rgbaColor=spec.floor_rgba)
    client.createMultiBody(0, -1, floor_visual, basePosition=[0, 0, -0.005])
    solids = []
    for block in spec.blocks:
        extents = [block.half[0], block.half[1], block.height / 2]
        visual = client.createVisualShape(p.GEOM_BOX, halfExtents=extents, rgbaColor=list(block.rgba))
        collision = client.createCollisionShape(p.GEOM_BOX, halfExtents=extents) if block.solid else -1
        body = client.createMultiBody(
            0, collision, visual, basePosition=[block.center[0], block.center[1], block.z0 + block.height / 2]
        )
        if block.solid:
            solids.append(body)
    return solids
