"""train.dagger's expert: its choice rule, and the claim its iteration 0 rests on (a recorded
state of a path-steer episode, reset and continued under the default route, is that
episode's own continuation)."""

from __future__ import annotations

import numpy as np
import pytest

from train.dagger import EXPERT_ACTIONS, collect, expert_labels, expert_outcomes

ID = "rmp_gym/ClutteredGoalReaching2D-v0"
KWARGS = {
    "nominal": "potential",
    "action_frame": "route",
    "action_scale": 4.0,
    "path_clearance": 0.3,
    "steer_gain": 3.0,
    "num_obstacles": 4,
}


def test_the_expert_keeps_the_default_unless_another_route_reaches_the_goal():
    inf = np.inf
    outcomes = np.array(
        [
            [300, 100, 200],  # the default reaches: kept, though another is sooner
            [inf, 250, 120],  # the default fails: the soonest other
            [inf, 90, inf],
            [inf, inf, inf],  # nothing reaches: the default
        ]
    )
    np.testing.assert_array_equal(expert_labels(outcomes), [0, 2, 1, 0])
    assert EXPERT_ACTIONS[0] == (0.0, 0.0)  # the default is the zero action: path-steer


def test_a_recorded_state_continues_its_own_episode_under_the_default_route():
    def zero(obs):
        return np.zeros((len(obs), 2), np.float32)

    states, success = collect(ID, KWARGS, zero, 4, seed=3, stride=15, record_steps=120)
    assert success.any()
    ep = int(np.flatnonzero(success)[0])
    rows = np.flatnonzero(states["episode"] == ep)
    pick = {k: v[rows[[0, -1]]] for k, v in states.items()}  # its first and a later state
    steps = expert_outcomes(ID, KWARGS, pick, EXPERT_ACTIONS[:1], horizon=1200)[:, 0]
    # from a state recorded j steps later it takes j steps fewer to the goal
    later = int(pick["step"][1] - pick["step"][0])
    assert later > 0 and np.isfinite(steps).all()
    assert steps[0] - steps[1] == pytest.approx(later, abs=1)
