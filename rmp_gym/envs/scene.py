"""What a rendered frame of an environment shows, besides robots, goals and trails."""

from __future__ import annotations

from dataclasses import dataclass

Interval = tuple[float, float]


@dataclass(frozen=True)
class Scene:
    """The static content of one instance's frame (task units).

    limits: axis limits ``((x0, x1), (y0, y1))``; robot_radius: drawn radius of each robot;
    goal_robots: for each goal block, the robot that owns it (its goal marker takes that
    robot's colour); title: frame title; box: a dashed rectangle ``((x0, x1), (y0, y1))``
    (the sampling box or the arena), or ``None``; walls: draw ``box`` solid (the arena's walls
    are barriers); obstacles: ``((centre, radius), ...)``
    circles; obstacle_margin: a dotted ring this far outside each obstacle (its safety
    margin), 0 for none; edges: robot pairs ``(i, j)`` joined by a line (a formation graph).
    """

    limits: tuple[Interval, Interval]
    robot_radius: float
    goal_robots: tuple[int, ...]
    title: str
    box: tuple[Interval, Interval] | None = None
    walls: bool = False
    obstacles: tuple[tuple[tuple[float, float], float], ...] = ()
    obstacle_margin: float = 0.0
    edges: tuple[tuple[int, int], ...] = ()
