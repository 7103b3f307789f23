"""Reference controller: pure pursuit along the A* global path, within the Ackermann limits.

It reads only what the env hands every controller: the observation (goal, costmap) and the
info's `global_path` (the 100-point A* path in the robot frame), for one env or a vector of
envs. The pure-pursuit command is checked against the costmap before it is sent: the
footprint is swept along each candidate command for `horizon` seconds and, if it would touch
an obstacle pixel, the safe candidate that best closes on the lookahead point is sent
instead (reversing and turning in place are then possible). It is the classical baseline of
the benchmarks and the env's behavioural check.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

OBSTACLE = 0  # costmap level of a laser hit (lerobot_env_ldp.sim.sensors.OBSTACLE)


@dataclass
class PurePursuit:
    lookahead: float = 1.6  # m
    wheelbase: float = 1.0
    max_speed: float = 0.6
    max_steering: float = 0.785
    dt: float = 0.4
    horizon: float = 1.2  # s swept by the safety check
    margin: float = 0.05  # m added to the footprint in the safety check
    robot_length: float = 1.0
    robot_width: float = 0.7
    costmap_extent: float = 12.0
    turn_weight: float = 1.0  # m per rad of bearing error when choosing a fallback command

    name = "pure_pursuit"

    def __post_init__(self):
        self._reversing: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the manoeuvre in progress (call at every episode start)."""
        self._reversing = None

    def act(self, observation: dict, info: dict) -> np.ndarray:
        """(2,) or (B, 2) actions (speed, steering) for one env or a batch of envs."""
        path = np.asarray(info["global_path"], dtype=np.float64)
        single = path.ndim == 2
        state = np.asarray(observation["agent_pos"], dtype=np.float64)
        costmap = np.asarray(observation["pixels"]["costmap"])
        if single:
            path, state, costmap = path[None], state[None], costmap[None]
        target, goal_dist = self._target(path, state[:, :2])
        nominal = self._pursue(target, goal_dist)
        return self._make_safe(nominal, target, costmap)[0 if single else slice(None)]

    def _target(self, path: np.ndarray, goal: np.ndarray):
        dist = np.hypot(path[..., 0], path[..., 1])
        beyond = dist >= self.lookahead
        first = np.where(beyond.any(axis=1), beyond.argmax(axis=1), path.shape[1] - 1)
        target = path[np.arange(len(path)), first]
        goal_dist = np.hypot(goal[:, 0], goal[:, 1])
        return np.where((goal_dist < self.lookahead)[:, None], goal, target), goal_dist

    def _pursue(self, target: np.ndarray, goal_dist: np.ndarray) -> np.ndarray:
        alpha = np.arctan2(target[:, 1], target[:, 0])
        ld = np.maximum(np.hypot(target[:, 0], target[:, 1]), 1e-6)
        steer = np.arctan2(2.0 * self.wheelbase * np.sin(alpha), ld)
        speed = self.max_speed * np.clip(np.cos(alpha), 0.2, 1.0)
        speed = np.minimum(speed, goal_dist / self.dt)  # do not overshoot the goal
        # Back up (a three-point turn) once the target is well behind, until it is ahead.
        if self._reversing is None or len(self._reversing) != len(alpha):
            self._reversing = np.zeros(len(alpha), dtype=bool)
        behind = np.where(self._reversing, np.abs(alpha) > np.pi / 4, np.abs(alpha) > 0.6 * np.pi)
        self._reversing = behind
        # Reversing with the opposite steering turns the robot toward the target.
        speed = np.where(behind, -0.5 * self.max_speed, speed)
        steer = np.where(behind, -np.sign(alpha) * self.max_steering, steer)
        return np.stack([speed, np.clip(steer, -self.max_steering, self.max_steering)], axis=1)

    def _candidates(self, nominal: np.ndarray) -> np.ndarray:
        v, s = self.max_speed, self.max_steering
        fixed = np.array(
            [[v / 2, 0], [v / 2, s], [v / 2, -s], [-v / 2, 0], [-v / 2, s], [-v / 2, -s], [0.0, 0.0]]
        )
        slow = nominal * np.array([0.5, 1.0])
        return np.concatenate([nominal[:, None], slow[:, None], np.broadcast_to(fixed, (len(nominal), 7, 2))], axis=1)

    def _make_safe(self, nominal: np.ndarray, target: np.ndarray, costmap: np.ndarray) -> np.ndarray:
        cand = self._candidates(nominal)  # (B, C, 2)
        b, c = cand.shape[:2]
        steps = int(round(self.horizon / self.dt)) * 2
        h = self.horizon / steps
        x = np.zeros((b, c)), np.zeros((b, c)), np.zeros((b, c))
        px, py, yaw = x
        hl, hw = self.robot_length / 2 + self.margin, self.robot_width / 2 + self.margin
        u = np.linspace(-1, 1, 5)
        outline = np.concatenate(
            [np.stack([np.full(5, hl), u * hw], 1), np.stack([np.full(5, -hl), u * hw], 1),
             np.stack([u * hl, np.full(5, hw)], 1), np.stack([u * hl, np.full(5, -hw)], 1)]
        )  # (20, 2)
        blocked = costmap[..., 0] == OBSTACLE  # (B, H, W)
        size = blocked.shape[1]
        res = self.costmap_extent / size
        first_hit = np.full((b, c), steps)  # sub-step of the first contact (steps: none)
        for k in range(steps):
            px = px + cand[..., 0] * h * np.cos(yaw)
            py = py + cand[..., 0] * h * np.sin(yaw)
            yaw = yaw + cand[..., 0] * h * np.tan(cand[..., 1]) / self.wheelbase
            cy, sy = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
            ox = px[..., None] + outline[:, 0] * cy - outline[:, 1] * sy  # (B, C, 20)
            oy = py[..., None] + outline[:, 0] * sy + outline[:, 1] * cy
            row = np.clip(np.floor(size / 2 - ox / res).astype(int), 0, size - 1)
            col = np.clip(np.floor(size / 2 - oy / res).astype(int), 0, size - 1)
            contact = blocked[np.arange(b)[:, None, None], row, col].any(axis=2)
            first_hit = np.where(contact & (first_hit == steps), k, first_hit)
        # The nominal command if it is safe; else the safe command ending nearest the
        # target; if none is safe, the one that stays clear longest.
        # Closing on the target counts, and so does facing it (a reverse turn gets closer to
        # facing it while moving away); standing still is the last resort (it never escapes).
        dx, dy = target[:, None, 0] - px, target[:, None, 1] - py
        bearing = np.abs(np.angle(np.exp(1j * (np.arctan2(dy, dx) - yaw))))
        score = np.hypot(dx, dy) + self.turn_weight * bearing - 1000.0 * first_hit
        score[:, -1] += 0.5
        score[:, 0] = np.where(first_hit[:, 0] == steps, -np.inf, score[:, 0])
        choice = np.argmin(score, axis=1)
        return cand[np.arange(b), choice].astype(np.float32)
