"""The length of the shortest path to the goal through a cluttered arena: a reward shaping.

Euclidean progress pays a robot for heading into a gap that is too narrow to pass and punishes
the detour around it.  ``PathDistance`` measures progress along the shortest path instead:
on a square grid over the arena ``[-a, a]²`` (spacing ``h``), Dijkstra's algorithm on the
16-connected graph of the cells whose clearance (distance to every obstacle surface and wall)
is at least ``clearance`` gives each cell its path length to the goal.  Gaps narrower than
``2 · clearance`` are closed.  A blocked cell (too close to a surface) takes the value of its
nearest open cell plus the straight distance to it, and a cell that no open path joins to the
goal takes the largest joined value plus its straight distance to the goal, so the field is
finite everywhere; a position reads it by bilinear interpolation.  The env's reward may
measure progress along it, and a policy may observe it (its value and the direction in which
it falls); the RMP-tree never reads it.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

#: the grid's neighbour offsets (row, column), one of each opposite pair: 16-connected (the
#: knight's moves too), so that a path's length is within 3 % of its straight length in any
#: direction (8-connected: 8 %)
STEPS = ((0, 1), (1, 0), (1, 1), (1, -1), (1, 2), (2, 1), (1, -2), (2, -1))


class PathDistance:
    """Shortest-path distance fields ``(B, n, n)`` of ``B`` instances over one arena.

    ``arena``: half-width ``a`` of the square arena (m); ``clearance``: the least distance of
    an open cell from every surface (m); ``spacing``: grid spacing ``h`` (m).
    """

    def __init__(self, batch: int, arena: float, clearance: float, spacing: float = 0.1):
        if not clearance > 0:
            raise ValueError(f"clearance must be positive, got {clearance!r}")
        self.arena, self.clearance, self.spacing = float(arena), float(clearance), float(spacing)
        self.n = int(round(2 * arena / spacing)) + 1
        axis = np.linspace(-arena, arena, self.n)
        self.points = np.stack(np.meshgrid(axis, axis, indexing="ij"), axis=-1)  # (n, n, 2)
        self.edges = self._grid_edges()
        self.fields = np.zeros((batch, self.n, self.n))

    def _grid_edges(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The grid graph's edges ``(tail, head, length)``, each once."""
        n, ids = self.n, np.arange(self.n * self.n).reshape(self.n, self.n)
        tails, heads, lengths = [], [], []
        for dr, dc in STEPS:
            rows = slice(0, n - dr)
            cols = slice(max(0, -dc), n - max(0, dc))
            shifted = ids[dr:, max(0, dc) : n + min(0, dc)]
            tails.append(ids[rows, cols].ravel())
            heads.append(shifted.ravel())
            lengths.append(np.full(tails[-1].size, self.spacing * np.hypot(dr, dc)))
        return np.concatenate(tails), np.concatenate(heads), np.concatenate(lengths)

    def clearance_grid(self, layout: np.ndarray) -> np.ndarray:
        """Distance ``(n, n)`` of every grid point to the nearest obstacle surface or wall;
        ``layout`` ``(K, 3)`` rows ``(x, y, radius)``."""
        p = self.points
        walls = self.arena - np.abs(p).max(axis=-1)
        gaps = np.linalg.norm(p[:, :, None] - layout[:, :2], axis=-1) - layout[:, 2]
        return np.minimum(walls, gaps.min(axis=-1))

    def field(self, layout: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Path length ``(n, n)`` from every grid point to ``goal`` ``(2,)`` (m)."""
        open_ = self.clearance_grid(layout) >= self.clearance
        tail, head, length = self.edges
        keep = open_.ravel()[tail] & open_.ravel()[head]
        size = self.n * self.n
        graph = coo_matrix((length[keep], (tail[keep], head[keep])), shape=(size, size))
        start = self._nearest_open(open_, goal)
        dist = dijkstra(graph.tocsr(), directed=False, indices=start).reshape(self.n, self.n)
        dist += np.linalg.norm(self.points[np.unravel_index(start, open_.shape)] - goal)
        straight = np.linalg.norm(self.points - goal, axis=-1)
        joined = np.isfinite(dist)
        dist[~joined] = dist[joined].max() + straight[~joined]
        # a blocked cell: its nearest open cell's value plus the straight way there
        _, (r, c) = ndimage.distance_transform_edt(~open_, return_indices=True)
        detour = np.linalg.norm(self.points - self.points[r, c], axis=-1)
        return np.where(open_, dist, dist[r, c] + detour)

    def _nearest_open(self, open_: np.ndarray, point: np.ndarray) -> int:
        """The flat index of the open grid point nearest to ``point``."""
        d = np.linalg.norm(self.points - point, axis=-1)
        return int(np.argmin(np.where(open_, d, np.inf)))

    def set(self, index: np.ndarray, layouts: np.ndarray, goals: np.ndarray) -> None:
        """Recompute the fields of instances ``index`` ``(m,)`` for their ``layouts``
        ``(m, K, 3)`` and ``goals`` ``(m, 2)``; instances of one layout and goal share one
        computation."""
        done = {}
        for i, layout, goal in zip(index, layouts, goals):
            key = (np.asarray(layout, float).tobytes(), np.asarray(goal, float).tobytes())
            if key not in done:
                done[key] = self.field(layout, goal)
            self.fields[i] = done[key]

    def __call__(self, q: np.ndarray, index=slice(None)) -> np.ndarray:
        """Path distance ``(m,)`` of positions ``q`` ``(m, 2)`` of instances ``index`` (all
        by default; m), bilinear in the grid."""
        u = np.clip((q + self.arena) / self.spacing, 0.0, self.n - 1.0)
        lo = np.minimum(np.floor(u).astype(int), self.n - 2)
        w = u - lo
        f = self.fields
        b = np.arange(len(f))[index]  # the instances' rows, without copying their fields
        r, c = lo[:, 0], lo[:, 1]
        return (
            f[b, r, c] * (1 - w[:, 0]) * (1 - w[:, 1])
            + f[b, r + 1, c] * w[:, 0] * (1 - w[:, 1])
            + f[b, r, c + 1] * (1 - w[:, 0]) * w[:, 1]
            + f[b, r + 1, c + 1] * w[:, 0] * w[:, 1]
        )

    def descent(self, q: np.ndarray, index=slice(None)) -> np.ndarray:
        """The unit direction ``(m, 2)`` in which the path distance falls fastest at ``q``
        ``(m, 2)`` (central differences over one grid spacing; zero where it is flat)."""
        h = self.spacing
        dx, dy = np.array([h, 0.0]), np.array([0.0, h])
        grad = np.stack(
            [self(q + dx, index) - self(q - dx, index), self(q + dy, index) - self(q - dy, index)],
            axis=1,
        )
        norm = np.linalg.norm(grad, axis=1, keepdims=True)
        return -grad / np.where(norm > 0, norm, 1.0)


def steer_towards(u: np.ndarray, v: np.ndarray, gain: float) -> np.ndarray:
    """The steering action ``clip(gain · (u − (u·v̂) v̂), −1, 1)`` ``(..., 2)`` that turns
    velocities ``v`` ``(..., 2)`` towards unit directions ``u`` ``(..., 2)``: only the part
    across the velocity (which the CLF leaves free); at rest ``u`` itself (where the
    action's gate is closed)."""
    speed = np.linalg.norm(v, axis=-1, keepdims=True)
    v_hat = v / np.where(speed > 0, speed, 1.0)
    across = u - np.sum(u * v_hat, axis=-1, keepdims=True) * v_hat
    return np.clip(gain * across, -1.0, 1.0)
