"""The speed baseline: one env at a time in plain Python, the way a paper author writes it.

CQL, SARSA and IQL (heuristic exploration + backtracking sweep) with the library's rules:
moves without corner cutting, octile rewards with the bump penalty, the step cap 4*H*W,
the stop rule, the epsilon schedules, heuristic rules a)-d) in their first 3 visits, lowest-
index greedy ties, and SARSA's Expected-SARSA bootstrap at a truncation. Where it differs,
on purpose: Python floats (float64) instead of float32, and ``random.Random(seed)`` instead
of the library's counter-based per-env streams, so its numbers follow the same distribution
but not the same draws (``tests/reference.py`` is the bit-exact reference; it emulates
float32 with numpy scalars and is several times slower). ``tests/test_plain_loop.py``
checks that the two agree in distribution. Used by ``benchmarks/throughput.py`` for the "plain"
rows and the ratios.

Example:
    >>> from iql_torch.world import load_shipped
    >>> grid, sc = load_shipped("paper-25-25")
    >>> out = run_plain(grid.obstacles.tolist(), sc[0].start, sc[0].goal, "iql", seed=0, max_episodes=50)
    >>> out["episodes"] <= 50 and out["total_steps"] > 0
    True
"""

from __future__ import annotations

import math
import random

D8 = [(0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1), (1, 0), (1, 1)]


def _tables(blocked):
    h, w = len(blocked), len(blocked[0])

    def free(r, c):
        return 0 <= r < h and 0 <= c < w and not blocked[r][c]

    nxt, legal = [], []
    for cell in range(h * w):
        r, c = divmod(cell, w)
        row, ok_list = [], []
        for a, (dr, dc) in enumerate(D8):
            ok = free(r, c) and free(r + dr, c + dc) and (not (dr and dc) or (free(r + dr, c) and free(r, c + dc)))
            row.append((r + dr) * w + c + dc if ok else cell)
            if ok:
                ok_list.append(a)
        nxt.append(row)
        legal.append(ok_list)
    return nxt, legal


def expected_value(qrow, legal_actions, eps: float) -> float:
    """``(1 - eps) * max + eps * mean`` of Q over the legal actions: SARSA's bootstrap at a truncation.

    Example:
        >>> expected_value([1.0, 3.0, 0.0], [0, 1], 0.5)
        2.5
    """
    vals = [qrow[b] for b in legal_actions]
    return (1.0 - eps) * max(vals) + eps * sum(vals) / len(vals)


def run_plain(blocked, start, goal, algo: str, *, seed: int = 0, max_episodes: int = 3000, repeat: int = 10,
              alpha: float = 0.1, gamma: float = 0.99, max_steps: int | None = None) -> dict:
    """Train one env to the paper's stop rule or ``max_episodes``; returns counts.

    ``max_steps``: the step cap per episode (default ``4 * H * W``, the library's).
    """
    h, w = len(blocked), len(blocked[0])
    nxt, legal = _tables(blocked)
    n_cells = h * w
    max_steps = max_steps or 4 * n_cells
    rng = random.Random(seed)
    q = [[0.0] * 8 for _ in range(n_cells)]
    s0, g = start[1] * w + start[0], goal[1] * w + goal[0]
    gr, gc = divmod(g, w)
    heading = []
    for cell in range(n_cells):
        r, c = divmod(cell, w)
        heading.append(int(round(math.atan2(r - gr, gc - c) / (math.pi / 4))) % 8)
    sarsa, iql = algo == "sarsa", algo == "iql"
    streak, last_path, total, episode = 0, None, 0, 0
    converged = False
    for episode in range(1, max_episodes + 1):
        if iql:
            eps = 0.001 if converged else (1.0 if episode == 1 else 1.0 / episode)
        else:
            eps = max(0.01, 0.995 ** (episode - 1))
        cell, t, prev = s0, 0, heading[s0]
        path, visits, memory = [cell], {cell: 1}, []

        def choose(cell, prev):
            lg = legal[cell]
            if rng.random() < eps:
                if iql and visits[cell] < 4:
                    ag = heading[cell]
                    for test in (0, 1, 2):
                        cands = [a for a in lg if min((a - ag) % 8, (ag - a) % 8) == test]
                        if cands:
                            return rng.choice(cands)
                    cands = [a for a in lg if min((a - prev) % 8, (prev - a) % 8) <= 1]
                    return rng.choice(cands or lg)
                return rng.choice(lg)
            qr = q[cell]
            return max(lg, key=qr.__getitem__)

        a = choose(cell, prev)
        while True:
            n = nxt[cell][a]
            bumped = n == cell
            r = (-1.4142135623730951 if a % 2 else -1.0) - (5.0 if bumped else 0.0)
            t += 1
            reached = n == g
            trunc = t >= max_steps and not reached
            a2 = None
            if reached:
                target = r
            elif sarsa and not trunc:
                a2 = choose(n, a)
                target = r + gamma * q[n][a2]
            elif sarsa:  # truncated: no next action is taken, bootstrap on its expectation
                target = r + gamma * expected_value(q[n], legal[n], eps)
            else:
                target = r + gamma * max(q[n][b] for b in legal[n])
            q[cell][a] += alpha * (target - q[cell][a])
            if iql:
                memory.append((cell, a, r))
            prev = a
            visits[n] = visits.get(n, 0) + 1
            cell = n
            path.append(cell)
            if reached or trunc:
                break
            a = a2 if a2 is not None else choose(cell, prev)
        total += t
        if reached and iql:
            for k in range(len(memory) - 1, -1, -1):
                s, a_, r_ = memory[k]
                if k == len(memory) - 1:
                    target = r_
                else:
                    s2 = memory[k + 1][0]
                    target = r_ + gamma * max(q[s2][b] for b in legal[s2])
                q[s][a_] += alpha * (target - q[s][a_])
        if reached:
            streak = streak + 1 if (tuple(path) == last_path and streak > 0) else 1
            last_path = tuple(path)
        else:
            streak = 0
        if not converged and streak >= repeat:
            converged = True
            break
    return {"episodes": episode, "total_steps": total, "converged": converged}
