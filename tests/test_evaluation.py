"""Path optimality: the fewest moves that end an episode in success, against a breadth-first search."""
from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from armnet_rl.evaluation import fewest_steps


def _bfs(start, target, step, radius, fine):
    """Moves of +-step and +-step/fine along each axis, until within radius (after >= 1 move)."""
    unit = step / fine
    moves = [(step, 0), (-step, 0), (0, step), (0, -step)]
    if fine > 1:
        moves += [(unit, 0), (-unit, 0), (0, unit), (0, -unit)]
    bound = int(200 / unit) + 2  # the starts lie within 150 px of the target
    seen, queue = set(), deque([((0, 0), 0)])  # the start is not "seen": an episode may come back to it
    while queue:
        (i, j), d = queue.popleft()
        for dx, dy in moves:
            k = (i + round(dx / unit), j + round(dy / unit))
            if k in seen or max(abs(k[0]), abs(k[1])) > bound:
                continue
            p = np.asarray(start) + np.asarray(k) * unit
            if np.hypot(*(p - target)) < radius:
                return d + 1
            seen.add(k)
            queue.append((k, d + 1))
    return -1


@pytest.mark.parametrize("fine", [1, 4])
def test_fewest_steps_is_the_shortest_path_on_the_lattice(fine):
    rng = np.random.default_rng(fine)
    target = np.array([300.0, 200.0])
    step, radius = 32.0, 24.0  # the far view's 4 cm and 3 cm at 8 px/cm
    if fine > 1:
        radius = 5.0  # a radius that only the fine lattice can hit from most starts
    starts = np.vstack([target + rng.uniform(-150, 150, (40, 2)).round(), target + [3, -2], target])
    got = fewest_steps(starts, target, step, radius, fine)
    want = [_bfs(s, target, step, radius, fine) for s in starts]
    assert got.tolist() == want
    assert got[-1] == 2  # a start on the target still has to move: out and back


def test_fewest_steps_per_start_step_and_unreachable():
    target = np.array([0.0, 0.0])
    starts = np.array([[40.0, 0.0], [40.0, 0.0]])
    # One start with a 4 px step: 10 moves; one with a 40 px step: 1 move.
    assert fewest_steps(starts, target, np.array([4.0, 40.0]), np.array([1.0, 1.0])).tolist() == [10, 1]
    # A radius smaller than the lattice's gap around the target: no policy can succeed.
    assert fewest_steps(np.array([[17.0, 17.0]]), target, 10.0, 1.0).tolist() == [-1]
