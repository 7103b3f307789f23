"""The four LDP scenarios, each a pure function of (scenario, split, episode index).

An episode's random stream is numpy's PCG64 seeded with SeedSequence([scenario id, split id,
index]): train and test can never share an episode, and the same triple gives the same
episode bit for bit on any machine or worker. A layout is redrawn from the same stream until
start and goal are clear of obstacles and joined by an A* path, so rejection is deterministic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import SimParams
from .pedestrians import PedestrianSpec
from .planning import GlobalPlanner, path_length
from .world import Circle, Obstacle, Rect, World, outer_walls

SCENARIOS = ("static", "dynamic", "maze", "zigzag")
SPLITS = ("train", "test")
MAX_ATTEMPTS = 200


@dataclass
class Episode:
    scenario: str
    split: str
    index: int
    world: World
    planner: GlobalPlanner
    start: np.ndarray  # (x, y, yaw)
    goal: np.ndarray  # (x, y)
    pedestrians: list[PedestrianSpec]
    shortest_path: np.ndarray  # taut A* path on the static inflated grid
    attempts: int

    @property
    def shortest_path_length(self) -> float:
        return path_length(self.shortest_path)


def check_scenario(name: str) -> str:
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; valid scenarios: {list(SCENARIOS)}")
    return name


def check_split(split: str) -> str:
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; valid splits: {list(SPLITS)}")
    return split


def episode_rng(scenario: str, split: str, index: int) -> np.random.Generator:
    if int(index) < 0:
        raise ValueError(f"episode index must be >= 0, got {index}")
    seq = np.random.SeedSequence([SCENARIOS.index(scenario), SPLITS.index(split), int(index)])
    return np.random.Generator(np.random.PCG64(seq))


@dataclass
class Layout:
    """What a scenario draws before start and goal: obstacles and where to spawn."""

    obstacles: list[Obstacle]
    walled: bool
    spawn: tuple[float, float]  # start and goal coordinates are drawn in [lo, hi]
    min_start_goal: float  # metres between start and goal
    n_pedestrians: int = 0
    start_y: tuple[float, float] | None = None  # restrict the start's y (zigzag)
    goal_y: tuple[float, float] | None = None


def _random_shape(rng, x, y, size_range) -> Obstacle:
    lo, hi = size_range
    if rng.random() < 0.5:
        return Circle(x, y, rng.uniform(lo, hi) / 2)
    return Rect(x, y, rng.uniform(lo, hi), rng.uniform(lo, hi), rng.uniform(0, math.pi))


def _layout_static(rng, p: SimParams):
    obstacles = [
        _random_shape(rng, *rng.uniform(1.0, p.world_size - 1.0, 2), (0.4, 1.4)) for _ in range(28)
    ]
    return Layout(obstacles, True, (1.5, p.world_size - 1.5), 6.0)


def _layout_dynamic(rng, p: SimParams):
    c = lambda: rng.uniform(2.0, 15.0, 2)  # noqa: E731
    obstacles = [
        Circle(*c(), 1.0),
        Rect(*c(), 4.0, 0.6, rng.uniform(0, math.pi)),
        Circle(*c(), 0.3),
        Rect(*c(), 0.5, 0.3, rng.uniform(0, math.pi)),
    ]
    return Layout(obstacles, False, (1.0, p.world_size - 1.0), 4.0, n_pedestrians=4)


# Six fixed long walls (7.4 m x 0.6 m) in the walled room, forming corridors and U-shaped
# pockets where a goal-greedy planner gets trapped.
MAZE_WALLS = (
    Rect(3.9, 4.0, 7.4, 0.6),
    Rect(8.2, 8.0, 7.4, 0.6),
    Rect(12.1, 12.0, 7.4, 0.6),
    Rect(12.0, 3.9, 7.4, 0.6, math.pi / 2),
    Rect(4.0, 12.1, 7.4, 0.6, math.pi / 2),
    Rect(8.2, 12.0, 7.4, 0.6, math.pi / 2),
)


def _layout_maze(rng, p: SimParams):
    small = [_random_shape(rng, *rng.uniform(2.5, 14.5, 2), (0.3, 0.6)) for _ in range(6)]
    return Layout(list(MAZE_WALLS) + small, True, (2.5, 14.5), 6.0)


def _layout_zigzag(rng, p: SimParams):
    s = p.world_size
    t = p.wall_thickness
    y_low, y_high = rng.uniform(5.0, 6.0), rng.uniform(10.0, 11.0)
    walls = [Rect(t + 4.4, y_low, 8.8, 1.0), Rect(s - t - 4.4, y_high, 8.8, 1.0)]
    if rng.random() < 0.5:  # mirror left-right
        walls = [Rect(s - w.x, w.y, w.length, w.width) for w in walls]
    small = [_random_shape(rng, *rng.uniform(1.0, s - 1.0, 2), (0.3, 0.8)) for _ in range(8)]
    lo, hi = 1.5, s - 1.5
    ends = [(lo, y_low - 1.5), (y_high + 1.5, hi)]  # start and goal at opposite ends
    if rng.random() < 0.5:
        ends.reverse()
    return Layout(walls + small, True, (lo, hi), 6.0, n_pedestrians=2, start_y=ends[0], goal_y=ends[1])


def _sample_free(rng, world: World, lo: float, hi: float, clearance: float, y_range=None):
    for _ in range(100):
        pt = rng.uniform(lo, hi, 2)
        if y_range is not None:
            pt[1] = rng.uniform(*y_range)
        if world.clearance(pt) >= clearance:
            return pt
    return None


def _pedestrians(rng, world, n, p: SimParams, lo, hi, robot_start, goal) -> list[PedestrianSpec] | None:
    specs = []
    clear = p.ped_radius + 0.3
    for _ in range(n):
        a = b = None
        for _ in range(50):
            a = _sample_free(rng, world, lo, hi, clear)
            b = _sample_free(rng, world, lo, hi, clear)
            if a is None or b is None:
                continue
            far = [np.hypot(*(a - q[:2])) > 2.0 for q in (robot_start, goal, *[np.array(s.start) for s in specs])]
            if all(far) and np.hypot(*(a - b)) > 3.0:
                break
        else:
            return None
        specs.append(PedestrianSpec(tuple(map(float, a)), tuple(map(float, b)), bool(rng.random() < p.ped_return_prob)))
    return specs


def make_episode(scenario: str, split: str, index: int, params: SimParams) -> Episode:
    check_scenario(scenario)
    check_split(split)
    rng = episode_rng(scenario, split, index)
    layout_fn = {"static": _layout_static, "dynamic": _layout_dynamic, "maze": _layout_maze, "zigzag": _layout_zigzag}[scenario]
    for attempt in range(1, MAX_ATTEMPTS + 1):
        layout = layout_fn(rng, params)
        obstacles = layout.obstacles
        if layout.walled:
            obstacles = outer_walls(params.world_size, params.wall_thickness) + obstacles
        world = World(obstacles, params.world_size)
        lo, hi = layout.spawn
        start = _sample_free(rng, world, lo, hi, params.spawn_clearance, layout.start_y)
        goal = _sample_free(rng, world, lo, hi, params.spawn_clearance, layout.goal_y)
        if start is None or goal is None or np.hypot(*(goal - start)) < layout.min_start_goal:
            continue
        planner = GlobalPlanner(world, params.grid_resolution, params.inflation, params.ped_radius)
        path = planner.plan(start, goal)
        if path is None:
            continue
        yaw = rng.uniform(-math.pi, math.pi)
        start_pose = np.array([start[0], start[1], yaw])
        peds = _pedestrians(rng, world, layout.n_pedestrians, params, lo, hi, start_pose, goal)
        if peds is None:
            continue
        return Episode(scenario, split, int(index), world, planner, start_pose, goal, peds, path, attempt)
    raise RuntimeError(f"could not draw a feasible {scenario} episode ({split} #{index}) in {MAX_ATTEMPTS} attempts")


def custom_episode(
    params: SimParams,
    obstacles: list[Obstacle],
    start: tuple[float, float, float],
    goal: tuple[float, float],
    pedestrians: list[PedestrianSpec] = (),
    walled: bool = False,
) -> Episode:
    """An episode from a hand-made layout (tests, demos, user scenarios); no feasibility
    check, so shortest_path may be a straight line when A* finds no path."""
    if walled:
        obstacles = outer_walls(params.world_size, params.wall_thickness) + list(obstacles)
    world = World(list(obstacles), params.world_size)
    planner = GlobalPlanner(world, params.grid_resolution, params.inflation, params.ped_radius)
    start = np.asarray(start, dtype=np.float64)
    goal = np.asarray(goal, dtype=np.float64)
    path = planner.plan(start[:2], goal)
    if path is None:
        path = np.stack([start[:2], goal])
    return Episode("custom", "test", 0, world, planner, start, goal, list(pedestrians), path, 1)
