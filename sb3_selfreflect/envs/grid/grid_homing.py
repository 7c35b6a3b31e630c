"""GridHoming-v0: the homing task on a small grid, a fast tabular world for tests and benchmarks."""

from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_selfreflect.envs.actions import FORWARD, TURN_LEFT, TURN_RIGHT

DEFAULT_LAYOUT: tuple[str, ...] = (
    "G....",
    ".....",
    "###..",
    ".....",
    "S....",
)
# Headings, clockwise from north: (row, column) change of one forward step.
_HEADINGS = np.array([(-1, 0), (0, 1), (1, 0), (0, -1)])


class GridHomingEnv(gym.Env):
    """
    A robot on a grid must get from behind a barrier to its home cell, with the actions of the
    paper's robot: forward, turn left, turn right.

    ## Action Space
    ``Discrete(3)``: 0 forward one cell, 1 turn left 90°, 2 turn right 90°. With probability
    ``slip_prob`` an action does nothing (loose mechanics).

    ## Observation Space
    ``Box(0, 1, (rows * columns * 4,), float32)``: a one-hot code of the cell and the heading
    (north, east, south, west).

    ## Rewards
    ``step_reward`` each step, plus ``turn_reward`` for a turn and ``bump_reward`` for driving into
    a wall or the edge (the robot stays put); ``goal_reward`` on reaching home. The defaults (0 per
    step, 1 at home) keep returns in (0, 1) for a sigmoid critic.

    ## Starting State
    The ``S`` cell of the layout, facing north (``start_heading``), or a random heading with
    ``random_start_heading=True``.

    ## Episode End
    Terminated on reaching the ``G`` cell; truncated after ``max_episode_steps`` (100 by default,
    set at registration).

    ## Info
    ``is_success`` (home reached), ``collided`` (bumped this step), ``position`` (row, column),
    ``heading`` (0–3), ``oracle_steps`` (fewest actions from the start pose to home).

    :param layout: rows of the map: ``.`` free, ``#`` wall, ``S`` start, ``G`` home
    :param start_heading: initial heading, 0 north, 1 east, 2 south, 3 west
    :param random_start_heading: draw the initial heading at each reset
    :param slip_prob: probability that an action has no effect
    :param step_reward: reward of every step
    :param turn_reward: extra reward of a turn
    :param bump_reward: extra reward of a bump
    :param goal_reward: reward on reaching home
    :param render_mode: ``"rgb_array"`` for a top-down picture, or ``None``
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        layout: tuple[str, ...] | list[str] = DEFAULT_LAYOUT,
        start_heading: int = 0,
        random_start_heading: bool = False,
        slip_prob: float = 0.0,
        step_reward: float = 0.0,
        turn_reward: float = 0.0,
        bump_reward: float = 0.0,
        goal_reward: float = 1.0,
        render_mode: str | None = None,
    ) -> None:
        rows = [list(row) for row in layout]
        if not rows or len({len(row) for row in rows}) != 1 or not {c for row in rows for c in row} <= set(".#SG"):
            raise ValueError(f"layout must be equal-length rows of '.', '#', 'S', 'G'; got {layout!r}")
        self.grid = np.array(rows)
        if (self.grid == "S").sum() != 1 or (self.grid == "G").sum() != 1:
            raise ValueError("layout needs exactly one start 'S' and one home 'G'")
        if start_heading not in range(4):
            raise ValueError(f"start_heading={start_heading!r} must be 0, 1, 2 or 3")
        if not 0.0 <= slip_prob < 1.0:
            raise ValueError(f"slip_prob={slip_prob!r} must lie in [0, 1)")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode={render_mode!r} is not supported; use 'rgb_array' or None")
        self.start = self._cell_of("S")
        self.goal = self._cell_of("G")
        self.start_heading = start_heading
        self.random_start_heading = random_start_heading
        self.slip_prob = slip_prob
        self.step_reward = step_reward
        self.turn_reward = turn_reward
        self.bump_reward = bump_reward
        self.goal_reward = goal_reward
        self.render_mode = render_mode
        rows, columns = self.grid.shape
        self.observation_space = spaces.Box(0.0, 1.0, (rows * columns * 4,), np.float32)
        self.action_space = spaces.Discrete(3)
        self.position = self.start
        self.heading = start_heading
        self.oracle_steps = self.shortest_path_length(self.start, start_heading)
        if self.oracle_steps is None:
            raise ValueError("layout: home cannot be reached from the start")

    def _cell_of(self, mark: str) -> tuple[int, int]:
        row, column = np.argwhere(self.grid == mark)[0]
        return int(row), int(column)

    def _free(self, cell: tuple[int, int]) -> bool:
        rows, columns = self.grid.shape
        return 0 <= cell[0] < rows and 0 <= cell[1] < columns and self.grid[cell] != "#"

    def _move(self, position: tuple[int, int], heading: int, action: int) -> tuple[tuple[int, int], int, bool]:
        if action == TURN_LEFT:
            return position, (heading - 1) % 4, False
        if action == TURN_RIGHT:
            return position, (heading + 1) % 4, False
        ahead = (position[0] + int(_HEADINGS[heading][0]), position[1] + int(_HEADINGS[heading][1]))
        return (ahead, heading, False) if self._free(ahead) else (position, heading, True)

    def shortest_path_length(self, position: tuple[int, int], heading: int) -> int | None:
        """
        :param position: (row, column)
        :param heading: 0–3
        :return: the fewest actions from this pose to home (breadth-first search), or None
        """
        seen = {(position, heading)}
        queue = deque([(position, heading, 0)])
        while queue:
            cell, head, steps = queue.popleft()
            if cell == self.goal:
                return steps
            for action in (FORWARD, TURN_LEFT, TURN_RIGHT):
                nxt_cell, nxt_head, _ = self._move(cell, head, action)
                if (nxt_cell, nxt_head) not in seen:
                    seen.add((nxt_cell, nxt_head))
                    queue.append((nxt_cell, nxt_head, steps + 1))
        return None

    def _observation(self) -> np.ndarray:
        obs = np.zeros(self.grid.size * 4, np.float32)
        obs[(self.position[0] * self.grid.shape[1] + self.position[1]) * 4 + self.heading] = 1.0
        return obs

    def _info(self, collided: bool) -> dict[str, Any]:
        return {
            "is_success": self.position == self.goal,
            "collided": collided,
            "position": self.position,
            "heading": self.heading,
            "oracle_steps": self.oracle_steps,
        }

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.position = self.start
        self.heading = int(self.np_random.integers(4)) if self.random_start_heading else self.start_heading
        self.oracle_steps = self.shortest_path_length(self.position, self.heading)
        return self._observation(), self._info(False)

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        action = int(action)
        collided = False
        if self.slip_prob == 0.0 or self.np_random.random() >= self.slip_prob:
            self.position, self.heading, collided = self._move(self.position, self.heading, action)
        reward = self.step_reward + (self.turn_reward if action != FORWARD else 0.0)
        reward += self.bump_reward if collided else 0.0
        terminated = self.position == self.goal
        if terminated:
            reward += self.goal_reward
        return self._observation(), float(reward), terminated, False, self._info(collided)

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        cell = 24
        rows, columns = self.grid.shape
        image = np.full((rows * cell, columns * cell, 3), 235, np.uint8)
        image[np.kron(self.grid == "#", np.ones((cell, cell), bool))] = (70, 70, 70)
        for (row, column), colour in ((self.goal, (60, 170, 60)), (self.position, (200, 60, 60))):
            image[row * cell + 4 : (row + 1) * cell - 4, column * cell + 4 : (column + 1) * cell - 4] = colour
        tip_row, tip_column = np.array(self.position) * cell + cell // 2 + _HEADINGS[self.heading] * (cell // 3)
        image[tip_row - 2 : tip_row + 2, tip_column - 2 : tip_column + 2] = (255, 255, 255)
        return image
