"""Draw the projection of docs/getting-started.md: a goal leaf's nominal force, the CLF
half-space of the forces that make its energy fall fast enough, and the projected force.

    .venv/bin/python docs/examples/projection_figure.py --out projection.png

Everything drawn is computed by the library: a 2D goal leaf (``ClfLeaf`` over the goal
attractor) in an RMP-tree at one state, with an action that pushes its nominal away from the
goal; its diagnostics give the nominal, its force the projected one.
"""

from __future__ import annotations

import argparse

import numpy as np

from rmp_gym.rmp import ClfLeaf, GoalAttractor, Node, Offset, RMPTree


def goal_leaf_forces(action=(1.0, 0.6)):
    """``(velocity, nominal, projected)`` of a goal leaf (each ``(2,)``, leaf coordinates):
    the robot 2 m right of and 1 m below its goal, moving right (away) at 1 m/s."""
    root = Node()
    root.add(Offset(np.array([0.0, 0.0])), ClfLeaf(GoalAttractor(), nominal="potential"))
    tree = RMPTree(root, dim=2)
    q, qd = np.array([[2.0, -1.0]]), np.array([[1.0, 0.0]])
    ev = tree.evaluate(q, qd, t=0.0, actions={"goal": np.array([action])})
    leaf = ev.leaves["goal"]
    if not leaf.clf.active[0, 0]:
        raise RuntimeError("the nominal already satisfies the CLF: nothing to draw")
    return qd[0], leaf.clf.nominal[0, 0], leaf.f[0, 0]


def draw(path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    zd, nominal, projected = goal_leaf_forces()
    bound = float(zd @ projected)  # the projection lands on the boundary żᵀf = b
    span = 1.3 * max(np.abs(nominal).max(), np.abs(projected).max(), 1.0)
    fig, ax = plt.subplots(figsize=(4.8, 4.2), dpi=100)
    grid = np.linspace(-span, span, 2)
    # the boundary żᵀf = b (ż = (1, 0) here: a vertical line) and the allowed side
    x_line = bound / zd[0]
    ax.axvspan(-span, x_line, color="tab:green", alpha=0.12, label="forces the CLF allows")
    ax.plot([x_line, x_line], grid, color="tab:green", lw=1.5)
    for f, color, label in (
        (nominal, "tab:red", "nominal (what the policy asked)"),
        (projected, "tab:blue", "projected (what the robot gets)"),
    ):
        ax.annotate("", xy=f, xytext=(0, 0), arrowprops=dict(arrowstyle="->", color=color, lw=2))
        ax.plot([], [], color=color, lw=2, label=label)
    ax.plot([nominal[0], projected[0]], [nominal[1], projected[1]], "k:", lw=1)
    ax.set_xlim(-span, span)
    ax.set_ylim(-span, span)
    ax.set_aspect("equal")
    ax.set_xlabel("force along x")
    ax.set_ylabel("force along y")
    ax.set_title("One goal leaf, one step: the projection", fontsize=10)
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="projection.png", help="where to write the PNG")
    draw(ap.parse_args(argv).out)


if __name__ == "__main__":
    main()
