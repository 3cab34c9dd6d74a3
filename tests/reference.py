"""A plain sequential reference: one env, plain Python, the way a paper author writes it.

It shares nothing with the library but the random-number definition
(``uniform_scalar``), and it emulates float32 arithmetic with numpy scalars so that the
batched code can be checked for *exact* equality, Q-table included. Paths are compared
as tuples of cells (no hashing), visits counted in a dict, the reverse sweep done right
away at the goal.
"""

from __future__ import annotations

import math

import numpy as np

from iql_torch.core.rng import uniform_scalar

F = np.float32
EXPLORE, CHOICE, SLIP, SLIP_DIR, START = 0, 1, 2, 3, 4
D8 = [(0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1), (1, 0), (1, 1)]
D4 = [(0, 1), (-1, 0), (0, -1), (1, 0)]


def pick(cands, u):
    """floor(u * n)-th candidate of a sorted list."""
    k = min(int(F(u) * F(len(cands))), len(cands) - 1)
    return cands[k]


class RefGrid:
    def __init__(self, blocked, n_actions=8, corner_cutting=False):
        self.blocked = [list(map(bool, row)) for row in blocked]
        self.h, self.w = len(blocked), len(blocked[0])
        self.na = n_actions
        self.deltas = D8 if n_actions == 8 else D4
        self.cc = corner_cutting

    def free(self, r, c):
        return 0 <= r < self.h and 0 <= c < self.w and not self.blocked[r][c]

    def move(self, cell, a):
        r, c = divmod(cell, self.w)
        dr, dc = self.deltas[a]
        ok = self.free(r, c) and self.free(r + dr, c + dc)
        if ok and dr and dc and not self.cc:
            ok = self.free(r + dr, c) and self.free(r, c + dc)
        return ((r + dr) * self.w + c + dc, False) if ok else (cell, True)

    def legal(self, cell):
        return [a for a in range(self.na) if not self.move(cell, a)[1]]


def reward_of(params, a, bumped, reached, na):
    goal, straight, diag, bump = (F(x) for x in params)
    r = diag if (na == 8 and a % 2 == 1) else straight
    r = F(r + F(bump * F(bumped)))
    return F(r + F(goal * F(reached)))


def epsilon(cfg, i, converged):
    kind, e0, emin, dec = cfg["schedule"]
    e0, emin, dec = float(F(e0)), float(F(emin)), float(F(dec))
    if cfg["staged"] and converged:
        return F(cfg["eps_final"])
    if cfg["staged"] and i <= cfg["heuristic_episodes"]:
        return F(1.0)
    if kind == "constant":
        return F(e0)
    if kind == "linear":
        e = e0 - (e0 - emin) * min((i - 1.0) / max(dec, 1.0), 1.0)
    elif kind == "multiplicative":
        e = e0 * dec ** (i - 1.0)
    else:
        e = e0 / i
    return F(max(e, emin))


def goal_heading(cell, goal, w, na):
    r, c = divmod(cell, w)
    gr, gc = divmod(goal, w)
    ang = math.atan2(float(r - gr), float(gc - c))
    return int(round(ang / (2 * math.pi / na))) % na


def circ(a, b, na):
    d = (a - b) % na
    return min(d, na - d)


def heuristic_candidates(cell, goal, prev, legal, w, na):
    ag = goal_heading(cell, goal, w, na)
    for test in (lambda a: circ(a, ag, na) == 0, lambda a: circ(a, ag, na) == 1,
                 lambda a: circ(a, ag, na) == 2, lambda a: circ(a, prev, na) <= 1):
        c = [a for a in legal if test(a)]
        if c:
            return c
    return legal


def masked_max(qrow, legal):
    return max(qrow[a] for a in legal) if legal else max(qrow)


def greedy(qrow, legal):
    cands = legal if legal else range(len(qrow))
    best = None
    for a in cands:
        if best is None or qrow[a] > qrow[best]:
            best = a
    return best


def run_reference(blocked, start, goal, cfg, *, seed, max_episodes, repeat=10, stop_on_converge=True,
                  n_actions=8, corner_cutting=False, reward=(0.0, -1.0, -math.sqrt(2), -5.0), max_steps=None,
                  slip=0.0, random_start_cells=None):
    """Run one env to the end; returns a dict of metrics and the Q-table (list of lists of float32)."""
    g = RefGrid(blocked, n_actions, corner_cutting)
    w, na = g.w, n_actions
    S = g.h * g.w
    max_steps = max_steps or 4 * S
    alpha, gamma = F(cfg["alpha"]), F(cfg["gamma"])
    # a scalar Q0, or a given initial table (``cfg["q_table"]``, S rows of A values: a heuristic init)
    Q = [[F(x) for x in row] for row in cfg["q_table"]] if "q_table" in cfg else [[F(cfg["q_init"])] * na for _ in range(S)]
    goal_cell = goal[1] * w + goal[0]
    counter = 0
    episode = 1
    streak, last_path = 0, None
    converged, conv_ep = False, -1
    steps_hist, succ_hist = [], []
    last_moves, last_oct, successes, total = -1, float("nan"), 0, 0

    def td(s, a, target):
        Q[s][a] = F(Q[s][a] + F(alpha * F(target - Q[s][a])))

    while True:
        if start is None:
            cands = [c for c in random_start_cells]
            cell = pick(cands, uniform_scalar(seed, counter, START))
        else:
            cell = start[1] * w + start[0]
        path = [cell]
        visits = {cell: 1}
        prev = goal_heading(cell, goal_cell, w, na)
        memory = []
        pending = None
        t, oct_len = 0, 0.0
        eps = epsilon(cfg, episode, converged)
        while True:
            legal = g.legal(cell)
            # --- select
            if F(uniform_scalar(seed, counter, EXPLORE)) < eps:
                if cfg["heuristic"] and visits[cell] - 1 < 3:
                    cands = heuristic_candidates(cell, goal_cell, prev, legal, w, na)
                else:
                    cands = legal or list(range(na))
                a = pick(cands, uniform_scalar(seed, counter, CHOICE))
            else:
                a = greedy(Q[cell], legal)
            if pending is not None:  # SARSA's deferred update
                ps, pa, pr = pending
                td(ps, pa, F(pr + F(gamma * Q[cell][a])))
                pending = None
            # --- step
            ex = a
            if slip > 0 and F(uniform_scalar(seed, counter, SLIP)) < F(slip):
                ex = (a - 1) % na if F(uniform_scalar(seed, counter, SLIP_DIR)) < 0.5 else (a + 1) % na
            nxt, bumped = g.move(cell, ex)
            reached = nxt == goal_cell
            r = reward_of(reward, ex, bumped, reached, na)
            counter += 1
            t += 1
            trunc = t >= max_steps and not reached
            nlegal = g.legal(nxt)
            if cfg["update"] == "sarsa":
                if reached:
                    td(cell, a, r)
                elif trunc:
                    td(cell, a, expected(Q[nxt], nlegal, eps, r, gamma))
                else:
                    pending = (cell, a, r)
            elif cfg["update"] == "expected_sarsa":
                td(cell, a, r if reached else expected(Q[nxt], nlegal, eps, r, gamma))
            else:
                td(cell, a, r if reached else F(r + F(gamma * masked_max(Q[nxt], nlegal))))
            if cfg["backtracking"]:
                memory.append((cell, a, r))
            prev = a
            visits[nxt] = visits.get(nxt, 0) + 1
            oct_len += 0.0 if bumped else (math.sqrt(2) if (na == 8 and ex % 2) else 1.0)
            cell = nxt
            path.append(cell)
            if reached or trunc:
                break
        # --- episode end
        total += t
        if reached and cfg["backtracking"]:
            for k in range(len(memory) - 1, -1, -1):
                s, a_, r_ = memory[k]
                if k == len(memory) - 1:
                    target = r_
                else:
                    s2 = memory[k + 1][0]
                    target = F(r_ + F(gamma * masked_max(Q[s2], g.legal(s2))))
                td(s, a_, target)
        steps_hist.append(t)
        succ_hist.append(reached)
        if reached:
            streak = streak + 1 if (last_path == tuple(path) and streak > 0) else 1
            last_path = tuple(path)
            last_moves, last_oct = t, oct_len
            successes += 1
        else:
            streak = 0
        newly = not converged and streak >= repeat
        if newly:
            converged, conv_ep = True, episode
        if episode >= max_episodes or (newly and stop_on_converge):
            break
        episode += 1
    return {
        "q": Q, "converged": converged, "converged_episode": conv_ep, "episodes": episode,
        "steps_history": steps_hist, "success_history": succ_hist, "repeated_moves": last_moves,
        "repeated_octile": last_oct, "successes": successes, "total_steps": total,
    }


def expected(qrow, legal, eps, r, gamma):
    cands = legal if legal else list(range(len(qrow)))
    mx = float(max(qrow[a] for a in cands))
    mean = sum(float(qrow[a]) for a in cands) / len(cands)
    e = float(eps)
    v = F((1.0 - e) * mx + e * mean)
    return F(r + F(gamma * v))
