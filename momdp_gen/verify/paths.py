"""The most probable path to a violation, on the closed loop: best-first search (Dijkstra
on -log p) over the chain's states, optionally with a small extra component (steps
taken, reward gathered) for bounded and reward properties."""
from __future__ import annotations

import heapq
import math

import numpy as np

MAX_POPS = 500_000  # the search gives up (no path shown) beyond this


def search(chain, starts: dict, step, is_target):
    """(states, probability) of the most probable path from `starts` (state -> weight) to a
    (state, extra) where `is_target(state, extra)`; `step(state, extra, next state, p)`
    gives the next extra, or None where the path may not go. None when there is none."""
    row = np.searchsorted(chain.src, np.arange(chain.n + 1))
    heap, best, back = [], {}, {}
    for s, w in starts.items():
        if w > 0:
            key = (s, None)
            heap.append((-math.log(w), key))
            best[key] = -math.log(w)
            back[key] = None
    heapq.heapify(heap)
    pops = 0
    while heap and pops < MAX_POPS:
        cost, key = heapq.heappop(heap)
        if cost > best.get(key, math.inf):
            continue
        pops += 1
        s, extra = key
        if is_target(s, extra):
            path = []
            while key is not None:
                path.append(key[0])
                key = back[key]
            return path[::-1], math.exp(-cost)
        for j in range(row[s], row[s + 1]):
            s2, p = int(chain.dst[j]), float(chain.p[j])
            e2 = step(s, extra, s2, p)
            if e2 is False:
                continue
            k2 = (s2, e2)
            c2 = cost - math.log(p)
            if c2 < best.get(k2, math.inf):
                best[k2] = c2
                back[k2] = key
                heapq.heappush(heap, (c2, k2))
    return None


def ends(chain) -> np.ndarray:
    """States where a run is over: terminal, `cut`, or a state that only loops to itself."""
    leaves = np.zeros(chain.n, dtype=bool)
    leaves[chain.src[chain.src != chain.dst]] = True
    return chain.labels.get("terminal", np.zeros(chain.n, dtype=bool)) | ~leaves


def unbounded(chain, starts, v, violated_at_zero: bool):
    """For an unbounded path formula with value v per state: a path to where the violation
    is certain (v = 0 when too little probability is the violation, v = 1 when too much),
    never through a state where it is impossible, followed on to where the run ends (a
    goal, say) when it can be."""
    bad = v <= 1e-12 if violated_at_zero else v >= 1 - 1e-12
    good = v >= 1 - 1e-12 if violated_at_zero else v <= 1e-12

    def step(s, e, s2, p):
        return False if good[s] else None

    end = bad & ends(chain)
    return search(chain, starts, step, lambda s, e: end[s]) or search(chain, starts, step, lambda s, e: bad[s])


def reachable(chain, target, through=None) -> np.ndarray:
    """Where the target can still be reached (through states of `through`, when given)."""
    can = target.copy()
    while True:
        more = np.zeros(chain.n, dtype=bool)
        more[chain.src[can[chain.dst]]] = True
        if through is not None:
            more &= through
        new = more & ~can
        if not new.any():
            return can
        can |= new


def bounded(chain, starts, left, right, k: int, violated_at_zero: bool):
    """For `left U<=k right`: too little probability, a path that leaves `left`, spends k
    steps before `right` or comes where `right` can no longer be reached; too much, a
    path reaching `right` within k steps through `left`."""
    go = left & ~right
    can = reachable(chain, right, left)

    def step(s, t, s2, p):
        t = t or 0
        return t + 1 if go[s] and t < k else False

    if violated_at_zero:
        end = ends(chain)  # a path on to where the run ends, when one is as likely
        return (search(chain, starts, step, lambda s, t: not right[s] and (
                    not left[s] or (t or 0) >= k or (not can[s] and end[s])))
                or search(chain, starts, step,
                          lambda s, t: not right[s] and (not left[s] or (t or 0) >= k or not can[s])))
    return search(chain, starts, step, lambda s, t: bool(right[s]))


def reward(chain, starts, r, target, bound: float, above: bool):
    """For `R [F target]`: a path to the target whose reward is above the bound (`above`)
    or below it; the reward so far is the extra component (kept at most just past it)."""
    def step(s, acc, s2, p):
        if target[s]:
            return False
        acc = round((acc or 0.0) + float(r[s]), 9)
        if above:
            return min(acc, round(bound + 1.0, 9))
        return acc if acc < bound else False

    def hit(s, acc):
        acc = acc or 0.0
        return bool(target[s]) and (acc > bound if above else acc < bound)

    return search(chain, starts, step, hit)
