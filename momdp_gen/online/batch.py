"""The one simulation core: many episodes of a policy on the true model at once, numpy
over episodes. `evaluate`, `study` and `simulate` run on it.

The true state (x, y) of each episode is drawn from the model: the start from a start
distribution (the initial belief, or a study's population), then (x', y') from T and o
from O, each from one uniform number of a stream that depends only on the seed, the
chunk of episodes and the step, so that several policies meet the same starts and the
same random stream (common random numbers). The robot acts as the Executor does: from
its belief over y at the observed x, by the policy's argmax vector (or its one-step
lookahead, or its controller's node). Beliefs are kept as rows of one (nodes x nY)
array: episodes at the same (x, belief, controller node) share a row, its action is
computed once (in batches), and each (row, x', o) leads to one next row, computed once
(in batches, by the branch's matrix). This is how APPL's pomdpeval caches its belief
tree; the table is compacted when it outgrows its share of the memory cap."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..belief import TINY, Branch, Dynamics, roots
from ..errors import InputError
from ..model import Model, distinct, wide
from ..policy import Policy
from ..runtime.limits import memory_cap
from ..runtime.threads import pinned

TIE = 1e-12  # the lookahead's margin for a better action, as the Executor's
DENSE_CHILDREN = 4096  # (x', o) pairs up to this get a dense child table per row
SCAN = 4  # transition rows up to this long are searched entry by entry, longer ones by halves


def stream(seed: int, chunk: int):
    """The random numbers of one chunk of episodes: a generator that depends only on
    (seed, chunk). Each step takes (the chunk's episodes) x 2 uniforms (transition, observation),
    whether or not an episode is still running, so every policy sees the same ones."""
    return np.random.default_rng([int(seed), int(chunk)])


def forward_many(br: Branch, B: np.ndarray) -> np.ndarray:
    """Branch.forward for each row of B (k, nY): the unnormalised next beliefs."""
    if br.m is not None:
        return B @ br.m
    k, n_y = B.shape[0], br.n_y
    if len(distinct(br.y2s)) == len(br.y2s):  # one entry per y2 (a move, a check): a gather
        out = np.zeros((k, n_y))
        out[:, br.y2s] = B[:, br.ys] * br.w
        return out
    idx = (np.arange(k)[:, None] * n_y + br.y2s[None, :]).ravel()
    return np.bincount(idx, weights=(B[:, br.ys] * br.w).ravel(), minlength=k * n_y).reshape(k, n_y)


def absorbing(model: Model) -> np.ndarray:
    """Per flat state (x, y), whether it is absorbing as APPL's terminal states are: every
    action keeps it with probability 1 and rewards 0 there."""
    n_y, S = model.n_y, model.n_states
    out = np.ones(S, dtype=bool)
    for a, t in enumerate(model.transitions):
        s, s2 = t.x * n_y + t.y, t.x2 * n_y + t.y2
        stay = np.bincount(s[s == s2], weights=t.p[s == s2], minlength=S)
        out &= (stay > 1 - 1e-9) & (model.reward[a].ravel() == 0)
    return out


class TrueModel:
    """Draws from the model itself: (x', y') from T given (x, y, a), o from O given
    (a, x', y'), and which states are `absorbing`. The transitions of every
    action are one sorted table keyed by a * S + s, each row's cumulative probabilities
    ending at exactly 1, so a step of all episodes is one search."""

    def __init__(self, model: Model):
        self.m = model
        n_y, S = model.n_y, model.n_states
        self.S = S
        keys, s2s, ps = [], [], []
        for a, t in enumerate(model.transitions):
            s, s2 = t.x * n_y + t.y, t.x2 * n_y + t.y2  # sorted by s, as a Transition is
            keys.append(a * S + wide(s)), s2s.append(s2), ps.append(t.p)  # a S + s can pass int32
        self.absorbing = absorbing(model)
        self.any_absorbing = bool(self.absorbing.any())
        self.keys, self.s2 = np.concatenate(keys), np.concatenate(s2s)
        self.x2o = (self.s2 // n_y) * model.n_o  # per entry: x' * nO, the start of its observations' columns
        p = np.concatenate(ps)
        n_rows = model.n_a * S
        # row bounds: a table when it is small beside the transitions, else a search
        self.indptr = np.searchsorted(self.keys, np.arange(n_rows + 1)) if n_rows <= 4 * len(p) + 1024 else None
        lo, hi = self._bounds(self.keys)
        cs = np.cumsum(p)
        before = np.where(lo > 0, cs[np.maximum(lo - 1, 0)], 0.0)
        self.cum = (cs - before) / (cs[hi] - before)
        self.cum[hi] = 1.0  # each row ends at exactly 1: a uniform below 1 always lands in it
        self.longest = int(np.max(hi - lo)) + 1 if len(p) else 1
        self.reward = model.reward.reshape(-1)  # R at a * S + s
        self.cobs = None
        obs = model.obs  # a dense array, or a reader's SparseObs (indexed alike, no reshape)
        if obs is not None and int(np.prod(obs.shape)) <= max(1 << 22, memory_cap() // 64):
            dense = obs if isinstance(obs, np.ndarray) else obs.dense()
            c = np.cumsum(dense.reshape(-1, model.n_o), axis=1)
            self.cobs = c[:, :-1] / c[:, -1:]  # the cumulative distribution, its last column (1) left out
            row = (self.keys // S) * S + self.s2  # per entry: its (a, s') row of cobs
            if model.n_o == 2:  # two observations: per entry the one number a uniform is compared with
                self.ob0 = self.cobs[row, 0]
            else:
                self.obs_row = row

    def _bounds(self, keys):
        if self.indptr is not None:
            return self.indptr[keys], self.indptr[keys + 1] - 1
        return np.searchsorted(self.keys, keys, side="left"), np.searchsorted(self.keys, keys, side="right") - 1

    def entry(self, key: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The transition entries drawn from the rows key = a * S + s by the uniforms u: the
        first entry of each row whose cumulative probability passes u. Its next state is
        s2[entry]."""
        cum = self.cum
        if self.longest <= SCAN:  # by steps: a row's last entry is 1 > u, so no step leaves it
            lo = self.indptr.take(key) if self.indptr is not None else np.searchsorted(self.keys, key, side="left")
            for _ in range(self.longest - 1):
                lo += cum.take(lo) <= u
            return lo
        lo, hi = self._bounds(key)
        for _ in range(int(np.ceil(np.log2(self.longest)))):  # by halves
            mid = (lo + hi) >> 1
            right = cum[mid] <= u
            lo = np.where(right, np.minimum(mid + 1, hi), lo)
            hi = np.where(right, hi, mid)
        return lo

    def observe(self, e: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The observations after the transition entries e, by the uniforms u."""
        m = self.m
        if m.obs is None:
            return np.zeros(len(e), dtype=np.int64)
        if self.cobs is not None:
            if m.n_o == 2:
                return (u >= self.ob0.take(e)).astype(np.int64)
            return (self.cobs[self.obs_row[e]] <= u[:, None]).sum(axis=1)
        a, s2 = self.keys[e] // self.S, self.s2[e]
        rows = m.obs[a, s2 // m.n_y, s2 % m.n_y]  # (n, nO), from either form
        cum = np.cumsum(rows, axis=1)
        return np.minimum((cum <= (u * cum[:, -1])[:, None]).sum(axis=1), m.n_o - 1)

    def flat_observe(self, e: np.ndarray, u: np.ndarray) -> np.ndarray:
        """x' * nO + o after the transition entries e, by the uniforms u: what the belief
        table's children are keyed by."""
        j = self.x2o.take(e)
        j += self.observe(e, u)
        return j

    def start(self, dist: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Flat start states drawn from dist (nX * nY) by the uniforms u."""
        cum = np.cumsum(dist)
        return np.minimum(np.searchsorted(cum, u * cum[-1], side="right"), len(dist) - 1)


class Beliefs:
    """The robot's side for many episodes: rows (x, belief over y, controller node), each
    with its action, and the row each (row, x', o) leads to, as the Executor would
    compute them (the same update, the same choice, the same re-entry of a controller)."""

    def __init__(self, model: Model, policy: Policy, lookahead: bool = False, dyn: Dynamics | None = None):
        policy.check_against(model)
        self.m, self.policy, self.lookahead = model, policy, lookahead
        self.ctrl = policy.controller
        self.dyn = dyn or Dynamics(model)
        self.k_children = model.n_x * model.n_o
        self.dense = self.k_children <= DENSE_CHILDREN
        per_row = model.n_y * 8 + (self.k_children * 8 if self.dense else 0) + 200
        self.max_rows = max(1024, memory_cap() // 4 // per_row)  # a quarter of the cap
        self._branch_at: dict = {}
        self.reentered = 0
        self.clear()

    def clear(self):
        m = self.m
        cap = 256
        self.n = 0
        self.xs = np.zeros(cap, dtype=np.int64)
        self.nodes = np.zeros(cap, dtype=np.int64)
        self.act = np.full(cap, -1, dtype=np.int64)
        self.rb = np.zeros(cap)  # the reward the row's action is expected to get at its belief
        self.B = np.zeros((cap, m.n_y))
        self.children = np.full((cap, self.k_children), -1, dtype=np.int64) if self.dense else None
        self.child_of: dict = {}
        self.index: dict = {}
        self.root_rows = {}

    def _grow(self, need: int):
        cap = len(self.xs)
        if need <= cap:
            return
        new = max(need, int(cap * 1.5) + 16)
        self.xs = np.resize(self.xs, new)
        self.nodes = np.resize(self.nodes, new)
        act = np.full(new, -1, dtype=np.int64)
        act[:cap] = self.act
        self.act = act
        self.rb = np.resize(self.rb, new)
        B = np.zeros((new, self.m.n_y))
        B[:cap] = self.B
        self.B = B
        if self.dense:
            ch = np.full((new, self.k_children), -1, dtype=np.int64)
            ch[:cap] = self.children
            self.children = ch

    def intern(self, x: int, b: np.ndarray, node: int) -> int:
        """The row of (x, b, node), added when new (its action is computed by `decide`)."""
        key = (int(x), int(node), np.round(b, 12).tobytes())
        got = self.index.get(key)
        if got is not None:
            return got
        r = self.n
        self._grow(r + 1)
        self.xs[r], self.nodes[r], self.B[r], self.act[r] = x, node, b, -1
        self.n += 1
        self.index[key] = r
        return r

    def root(self, x: int) -> int:
        """The row an episode starting at x begins with: the initial belief there (uniform
        where it has none) and, for a controller, its start node as the Executor's reset
        takes it (its start for the one initial x, else the best node there)."""
        got = self.root_rows.get(x)
        if got is not None and got < self.n:
            return got
        starts = roots(self.m)
        b = next((b for _, x0, b in starts if x0 == x), np.full(self.m.n_y, 1.0 / self.m.n_y))
        node = -1
        if self.ctrl is not None:
            node = self.ctrl.start if len(starts) == 1 else self.ctrl.reenter(self.m, x, b)
        r = self.root_rows[x] = self.intern(x, b, node)
        self.decide()
        return r

    # --- actions --------------------------------------------------------------
    def decide(self):
        """The action of every row that has none yet, in batches per x."""
        todo = np.flatnonzero(self.act[:self.n] < 0)
        if not len(todo):
            return
        xs = self.xs[todo]
        if self.ctrl is not None and not self.lookahead:
            self.act[todo] = self.ctrl.actions[self.nodes[todo]]
        else:
            for x in distinct(xs):
                rows = todo[xs == x]
                B = self.B[rows]
                self.act[rows] = self._lookahead(int(x), B) if self.lookahead else self._argmax(int(x), B)
        self.rb[todo] = np.einsum("ij,ij->i", self.B[todo], self.m.reward[self.act[todo], xs])

    def _argmax(self, x: int, B: np.ndarray) -> np.ndarray:
        idx, _ = self.policy.best_many(x, B)
        return self.policy.actions[idx]

    def _lookahead(self, x: int, B: np.ndarray) -> np.ndarray:
        m, g = self.m, self.m.discount
        best = np.full(len(B), -np.inf)
        best_a = np.zeros(len(B), dtype=np.int64)
        for a in range(m.n_a):
            q = B @ m.reward[a, x]
            for br in self.dyn.branches(a, x):
                F = forward_many(br, B)
                p = F.sum(axis=1)
                ok = p > TINY
                if ok.any():
                    _, v = self.policy.best_many(br.x2, F[ok] / p[ok, None])
                    q[ok] += g * p[ok] * v
            better = q > best + TIE
            best = np.where(better, q, best)
            best_a = np.where(better, a, best_a)
        return best_a

    # --- successors -----------------------------------------------------------
    def branch(self, a: int, x: int, x2: int, o: int) -> Branch | None:
        table = self._branch_at.get((a, x))
        if table is None:
            table = self._branch_at[(a, x)] = {(br.x2, br.o): br for br in self.dyn.branches(a, x)}
        return table.get((x2, o))

    def next_rows(self, rows: np.ndarray, x2: np.ndarray, o: np.ndarray) -> np.ndarray:
        """The row each episode goes to after seeing (x', o) from its row."""
        return self.next_of(rows, x2 * self.m.n_o + o)

    def next_of(self, rows: np.ndarray, j: np.ndarray) -> np.ndarray:
        """next_rows by the flat observations j = x' * nO + o."""
        if self.dense:
            at = rows * self.k_children
            at += j
            nxt = self.children.ravel().take(at)  # a flat gather: faster than a 2-D one
            if len(nxt) and nxt.min() < 0:
                miss = np.flatnonzero(nxt < 0)
                keys = distinct(rows[miss] * self.k_children + j[miss])
                got = self._children(keys // self.k_children, keys % self.k_children)
                self.children[keys // self.k_children, keys % self.k_children] = got
                nxt[miss] = self.children[rows[miss], j[miss]]
            return nxt
        keys = rows.astype(object) * self.k_children + j if self.n * self.k_children >= 2 ** 62 else \
            rows * self.k_children + j
        uk, inv = np.unique(keys, return_inverse=True)
        out = np.array([self.child_of.get(int(k), -1) for k in uk], dtype=np.int64)
        miss = np.flatnonzero(out < 0)
        if len(miss):
            mk = uk[miss]
            got = self._children(np.array([int(k) // self.k_children for k in mk], dtype=np.int64),
                                 np.array([int(k) % self.k_children for k in mk], dtype=np.int64))
            for k, c in zip(mk, got):
                self.child_of[int(k)] = int(c)
            out[miss] = got
        return out[inv]

    def _children(self, rows: np.ndarray, j: np.ndarray) -> np.ndarray:
        """New rows for the (row, flat observation j) pairs: the belief update by the branch
        (unchanged where the observation has zero probability, as the Executor leaves it),
        the controller's next node (re-entered at the best node where the file has none)."""
        m = self.m
        x2s, os_ = j // m.n_o, j % m.n_o
        acts, xs = self.act[rows], self.xs[rows]
        out = np.empty(len(rows), dtype=np.int64)
        order = np.lexsort((os_, x2s, xs, acts))
        keys = np.stack([acts, xs, x2s, os_], axis=1)[order]
        cut = np.flatnonzero(np.any(keys[1:] != keys[:-1], axis=1)) + 1  # where a group begins
        for grp in np.split(order, cut):
            i0 = grp[0]
            a, x, x2, o = int(acts[i0]), int(xs[i0]), int(x2s[i0]), int(os_[i0])
            B = self.B[rows[grp]]
            br = self.branch(a, x, x2, o)
            if br is None:
                new, p = B.copy(), np.zeros(len(grp))
            else:
                F = forward_many(br, B)
                p = F.sum(axis=1)
                ok = p > TINY
                new = np.where(ok[:, None], F / np.where(ok, p, 1.0)[:, None], B)
            nodes = np.full(len(grp), -1, dtype=np.int64)
            if self.ctrl is not None:
                nodes = self.ctrl.succ[self.nodes[rows[grp]], x2 * m.n_o + o].astype(np.int64)
                lost = np.flatnonzero(nodes < 0)
                if len(lost):
                    self.reentered += len(lost)
                    flat = self.ctrl.flat_vectors[:, x2 * m.n_y:(x2 + 1) * m.n_y]
                    nodes[lost] = np.argmax(new[lost] @ flat.T, axis=1)
            for k, i in enumerate(grp):
                out[i] = self.intern(x2, new[k], nodes[k])
        self.decide()
        return out

    def compact(self, live: np.ndarray) -> np.ndarray:
        """Keep only the rows in `live` (and the roots): the table starts afresh with them;
        returns their new numbers."""
        keep = distinct(np.concatenate([live, np.fromiter(self.root_rows.values(), dtype=np.int64)]))
        xs, nodes, act, rb, B = self.xs[keep], self.nodes[keep], self.act[keep], self.rb[keep], self.B[keep]
        roots_ = {x: int(np.searchsorted(keep, r)) for x, r in self.root_rows.items()}
        self.clear()
        self._grow(len(keep))
        self.n = len(keep)
        self.xs[:self.n], self.nodes[:self.n], self.act[:self.n], self.rb[:self.n], self.B[:self.n] = \
            xs, nodes, act, rb, B
        for r in range(self.n):
            self.index[(int(xs[r]), int(nodes[r]), np.round(B[r], 12).tobytes())] = r
        self.root_rows = roots_
        return np.searchsorted(keep, live)


@dataclass
class Episodes:
    """What a chunk of episodes did: per episode the discounted return of the rewards it
    got, the same with the reward expected at the robot's belief (pomdpeval's estimator:
    the same mean, less spread), the undiscounted return, the steps taken, whether it
    ended (an absorbing state, or a stop state), the last x, and how many of its actions
    were among the counted ones."""

    discounted: np.ndarray
    believed: np.ndarray
    total: np.ndarray
    length: np.ndarray
    ended: np.ndarray
    last_x: np.ndarray
    counted: np.ndarray
    steps_done: int  # steps simulated (fewer than asked when stopped)


def run(model: Model, beliefs: Beliefs, truth: TrueModel, episodes: int, steps: int, seed: int = 0, **kw) -> Episodes:
    """`_run` with BLAS on one thread: its products are small, and a second thread waiting
    on each one took Hallway's lookahead from seconds to minutes on a loaded machine."""
    global _threads
    if pinned():
        return _run(model, beliefs, truth, episodes, steps, seed, **kw)
    if _threads is None:  # found once: a search of the loaded libraries per chunk took 0.7 ms
        from threadpoolctl import ThreadpoolController
        _threads = ThreadpoolController()
    with _threads.limit(limits=1, user_api="blas"):
        return _run(model, beliefs, truth, episodes, steps, seed, **kw)


_threads = None


def _run(model: Model, beliefs: Beliefs, truth: TrueModel, episodes: int, steps: int, seed: int = 0,
         chunk: int = 0, start: np.ndarray | None = None, stop_x=None, count=None, record=None,
         should_stop=None) -> Episodes:
    """`episodes` episodes of at most `steps` steps, the chunk `chunk` of the stream `seed`.

    start: the distribution of the true start state over (x, y) (default: the initial
    belief); the robot's belief is always the model's. stop_x: observable states where
    an episode ends once the robot has acted there (a task's goals: their reward is
    counted); episodes also end at an absorbing state. count: actions whose uses are
    counted. record(t, idx, s, rows, a, s2, o, r, next_rows): called every step with the
    running episodes' numbers (for `simulate`). should_stop(): checked every step; when true, the
    episodes end where they are."""
    m = model
    n_y, S, g = m.n_y, m.n_states, m.discount
    rng = stream(seed, chunk)
    dist = (m.initial if start is None else start).ravel()
    s0 = truth.start(dist, rng.random(episodes))
    rows0 = np.empty(episodes, dtype=np.int64)
    for x in distinct(s0 // n_y):
        rows0[s0 // n_y == x] = beliefs.root(int(x))
    stop = np.zeros(m.n_x, dtype=bool)
    if stop_x is not None:
        stop[list(stop_x)] = True
    counted_a = np.zeros(m.n_a, dtype=bool)
    if count is not None:
        counted_a[list(count)] = True
    out = Episodes(np.zeros(episodes), np.zeros(episodes), np.zeros(episodes), np.zeros(episodes, dtype=np.int64),
                   truth.absorbing[s0].copy(), s0 // n_y, np.zeros(episodes, dtype=np.int64), steps)
    # the running episodes, kept packed: their numbers, states, rows and sums so far
    idx = np.flatnonzero(~out.ended)
    s, rows = s0[idx], rows0[idx]
    disc, bel, tot = np.zeros(len(idx)), np.zeros(len(idx)), np.zeros(len(idx))
    cnt = np.zeros(len(idx), dtype=np.int64)
    weight = 1.0
    counting = count is not None

    def settle(sel, t):  # the episodes in sel are over after t steps (or the run is): their sums go out
        e = idx[sel]
        out.discounted[e], out.believed[e], out.total[e], out.counted[e] = disc[sel], bel[sel], tot[sel], cnt[sel]
        out.last_x[e], out.length[e] = s[sel] // n_y, t
    t = 0
    for t in range(steps):
        u = rng.random((2, episodes))
        if not len(idx):
            break
        if should_stop is not None and should_stop():
            out.steps_done = t
            break
        if beliefs.n > beliefs.max_rows:
            rows = beliefs.compact(rows)
        if len(idx) < episodes:
            u = u[:, idx]
        a = beliefs.act.take(rows)
        key = a * S
        key += s
        r = truth.reward.take(key)
        disc += r * weight
        rb = beliefs.rb.take(rows)
        rb *= weight
        bel += rb
        tot += r
        here = stop[s // n_y] if stop_x is not None else None
        if counting:  # an action at a stop state changes nothing: not counted
            cnt += counted_a[a] if here is None else counted_a[a] & ~here
        e = truth.entry(key, u[0])
        s2 = truth.s2.take(e)
        j = truth.flat_observe(e, u[1])
        nxt = beliefs.next_of(rows, j)
        if record is not None:
            record(t, idx, s, rows, a, s2, j % m.n_o, r, nxt)
        done = truth.absorbing[s2] if truth.any_absorbing else None
        if here is not None:
            s2 = np.where(here, s, s2)
            nxt = np.where(here, rows, nxt)
            done = here if done is None else done | here
        s, rows = s2, nxt
        weight *= g
        if done is not None and done.any():
            out.ended[idx[done]] = True
            settle(done, t + 1)
            keep = ~done
            idx, s, rows = idx[keep], s[keep], rows[keep]
            disc, bel, tot, cnt = disc[keep], bel[keep], tot[keep], cnt[keep]
    else:
        t = steps
    settle(np.ones(len(idx), dtype=bool), t)
    return out


def check_size(model: Model, episodes: int, steps: int, policies: int = 1, chunk: int | None = None) -> None:
    """Refuse, before any work, a run whose arrays go beyond the memory cap: per episode
    and policy its results (5 numbers), per episode of a chunk its state (about 12)."""
    from ..runtime.limits import size
    if episodes < 1:
        raise InputError(f"episodes: {episodes}; an evaluation needs at least one")
    if steps < 1:
        raise InputError(f"steps: {steps}; an episode needs at least one")
    chunk = chunk or episodes
    need = episodes * policies * 5 * 8 + min(chunk, episodes) * (12 * 8 + 2 * model.n_o * 8)
    if need > memory_cap():
        raise InputError(f"{episodes:,} episodes of {policies} polic{'ies' if policies > 1 else 'y'} need about "
                         f"{size(need)}, beyond the memory cap of {size(memory_cap())} "
                         "(MOMDP_MAX_STATES raises it)")
