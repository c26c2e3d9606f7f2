"""The embedded SARSOP solver (Kurniawati, Hsu and Lee 2008) on the MOMDP structure.

Beliefs are over Y only, at a known x (as APPL does). The lower bound is a set of
alpha vectors per x, started from blind policies; the upper bound is the sawtooth
over belief points per x, started from the fast informed bound. Trials descend
the belief tree toward optimally reachable beliefs (upper-bound action, largest
weighted excess gap) and stop with SARSOP's targets, each trial aiming at half the
current gap at the initial belief (as APPL); the beliefs of the path are backed up
on the way back, each once, and beliefs met more than once in a trial (a cycle) are
backed up together until they settle. Vectors that are best at no belief of the
tree are pruned, and so are points the other points already imply. Each node
caches its bounds and brings them up to date with only the vectors and points
added since. It stops when the gap at the initial belief is below the precision,
at the timeout, or on Ctrl-C.
"""
from __future__ import annotations

import math
import random
import time
from dataclasses import dataclass, field

import numpy as np

from .belief import Branch, Dynamics, roots
from .model import Model
from .policy import Policy
from .signals import StopRequest, stop_requests

__all__ = ["Branch", "Dynamics", "Result", "Sarsop", "solve"]  # Branch, Dynamics: from .belief, as before

TRIAL_IMPROVEMENT = 0.5  # a trial's target: this fraction of the gap at the initial belief (APPL's default)


@dataclass
class FlatMatrix:
    """A sparse transition matrix; `P @ v` sums over successors with bincount."""

    src: np.ndarray
    dst: np.ndarray
    p: np.ndarray
    n: int

    @classmethod
    def of(cls, model: Model, a: int) -> "FlatMatrix":
        """P_a over flat states s = x * nY + y, for bound initialisation."""
        t = model.transitions[a]
        return cls(t.x * model.n_y + t.y, t.x2 * model.n_y + t.y2, t.p, model.n_states)

    def __matmul__(self, v):
        return np.bincount(self.src, weights=self.p * v[self.dst], minlength=self.n)


@dataclass(eq=False)
class Node:
    """A belief b over Y at x. Its bounds are cached: the lower bound over the vectors
    seen so far at x, the upper bound over the points seen so far; both are brought up
    to date with only what was added since (a prune or a corner change resets them)."""

    x: int
    b: np.ndarray
    children: list | None = field(default=None, repr=False)  # per action: list of (branch, prob, Node)
    l_val: float = -np.inf
    l_idx: int = 0
    l_seen: int = 0
    l_ver: int = -1
    u_val: float = np.inf
    u_seen: int = 0
    u_ver: int = -1


@dataclass
class Result:
    policy: Policy
    lower: float
    upper: float
    reason: str
    seconds: float
    trials: int
    backups: int


HEADER = (" Time   |#Trial |#Backup |LBound    |UBound    |Precision  |#Alphas |#Beliefs  ")
RULE = "-" * 79


def _row(t, trials, backups, lb, ub, n_alpha, n_bel) -> str:
    return (f" {t:<7.3g} {trials:<7d} {backups:<8d} {lb:<10.6g} {ub:<10.6g} "
            f"{ub - lb:<11.6g} {n_alpha:<8d} {n_bel:<10d}")


class Sarsop:
    def __init__(self, model: Model, precision: float = 1e-3, timeout: float | None = None,
                 progress=None, seed: int = 0, max_depth: int = 500):
        self.m = model
        self.g = model.discount
        self.eps = precision
        self.timeout = timeout
        self.progress = progress  # callable(str) or None
        self.rng = random.Random(seed)  # Python's: numpy.random costs 10 ms of start-up
        self.max_depth = max_depth
        self.dyn = Dynamics(model)
        self.backups = 0
        self.trials = 0
        self.nodes: dict[tuple, Node] = {}
        self.nodes_at: dict[int, list[Node]] = {}
        self.stop = StopRequest()  # set by SIGINT / SIGTERM while solve() runs
        self.t0 = time.process_time()

    def halted(self) -> str | None:
        """Why to stop now, if at all: a signal, or the timeout (which covers set-up)."""
        if self.stop:
            return f"interrupted ({self.stop.name})"
        if self.timeout is not None and time.process_time() - self.t0 >= self.timeout:
            return "Preset timeout reached"
        return None

    # --- bounds initialisation ------------------------------------------------
    def _init_bounds(self):
        """Blind-policy vectors below, the fast informed bound above. Value iteration runs
        from the valid side, so every iterate is a valid bound and it may stop at `tol`."""
        m = self.m
        n_a, n_x, n_y = m.n_a, m.n_x, m.n_y
        mats = [FlatMatrix.of(m, a) for a in range(n_a)]
        r = m.reward.reshape(n_a, -1)
        g = self.g
        tol = max(1e-10, self.eps * (1 - g) / 4)
        span = max(float(r.max() - r.min()), 1e-12) / (1 - g)
        iters = int(math.ceil(math.log(tol / span) / math.log(g))) if g > 0 else 1
        iters = max(1, min(iters, 5000))
        # lower: each action forever, iterated up from min R / (1 - g)
        low = np.repeat((r.min(axis=1) / (1 - g))[:, None], r.shape[1], axis=1)
        for _ in range(iters):  # a signal or the timeout stops it: every iterate is a lower bound
            new = np.stack([r[a] + g * (mats[a] @ low[a]) for a in range(n_a)])
            done = np.max(np.abs(new - low)) < tol
            low = new
            if done or self.halted():
                break
        low = low.reshape(n_a, n_x, n_y)
        self.alphas, self.alpha_act = [], []
        prune = True
        for x in range(n_x):
            if prune and x % 1000 == 999 and self.halted():
                prune = False  # stopping: the remaining vectors are kept unpruned (still a bound)
            keep = _undominated(low[:, x]) if prune else np.ones(n_a, dtype=bool)
            self.alphas.append(low[keep, x])
            self.alpha_act.append(np.flatnonzero(keep))
        # upper: the fully observable MDP, iterated down from max R / (1 - g), then FIB
        v = np.full(r.shape[1], r.max() / (1 - g))
        for _ in range(iters):  # every iterate is an upper bound
            new = np.max([r[a] + g * (mats[a] @ v) for a in range(n_a)], axis=0)
            done = np.max(np.abs(new - v)) < tol
            v = new
            if done or self.halted():
                break
        fib = v if self.halted() else self._fib(v, r, mats, iters, tol)
        self.corner = fib.reshape(n_x, n_y).copy()
        self.u_ver = [0] * n_x  # bumped when a corner value changes
        self.l_ver = [0] * n_x  # bumped when vectors are pruned
        self.pts = [np.zeros((0, n_y)) for _ in range(n_x)]
        self.pt_inv = [np.zeros((0, n_y)) for _ in range(n_x)]  # 1 / point, inf off its support
        self.pt_val = [np.zeros(0) for _ in range(n_x)]
        self.pt_gap = [np.zeros(0) for _ in range(n_x)]  # value - corner . point
        self.pts_next_prune = [0] * n_x  # prune points again above this many
        self.alphas_next_prune = [0] * n_x  # and vectors

    def _fib(self, v_mdp, r, mats, iters, tol, budget=2e8):
        """Fast informed bound, started from the MDP value: every iterate is a valid upper
        bound, so the iteration may stop early on large models (work capped by `budget`)."""
        m, g = self.m, self.g
        n_a = m.n_a
        q = np.stack([r[a] + g * (mats[a] @ v_mdp) for a in range(n_a)])
        groups = []  # per (a, o): the successor weights grouped by (x, y, x')
        for a, t in enumerate(m.transitions):
            for o in range(m.n_o):
                w = t.p if m.obs is None else t.p * m.obs[a, t.x2, t.y2, o]
                nz = w > 0
                key = (t.x[nz] * m.n_y + t.y[nz]) * m.n_x + t.x2[nz]
                uniq, inv = np.unique(key, return_inverse=True)
                n = len(uniq)
                idx = (inv[None, :] + n * np.arange(n_a)[:, None]).ravel()
                groups.append((a, w[nz], t.x2[nz] * m.n_y + t.y2[nz], idx, uniq // m.n_x, n))
        work = sum(len(gr[1]) for gr in groups) * n_a
        max_iter = int(min(iters, max(5, budget // max(work, 1))))
        for _ in range(max_iter):
            new = r.copy()
            for a, w, dst, idx, src, n in groups:
                per_next = np.bincount(idx, weights=(w[None, :] * q[:, dst]).ravel(), minlength=n * n_a)
                best = per_next.reshape(n_a, n).max(axis=0)
                new[a] += g * np.bincount(src, weights=best, minlength=r.shape[1])
            new = np.minimum(new, q)
            done = np.max(np.abs(new - q)) < tol
            q = new
            if done or self.halted():
                break
        return q.max(axis=0)

    # --- bound evaluation (incremental, per node) ----------------------------------
    def lb(self, n: Node) -> float:
        """max over the alpha vectors at x of alpha . b; `n.l_idx` is the argmax."""
        pool, ver = self.alphas[n.x], self.l_ver[n.x]
        if n.l_ver != ver:
            n.l_val, n.l_idx, n.l_seen, n.l_ver = -np.inf, 0, 0, ver
        if n.l_seen < len(pool):
            vals = pool[n.l_seen:] @ n.b
            k = int(vals.argmax())
            if vals[k] > n.l_val:
                n.l_val, n.l_idx = float(vals[k]), n.l_seen + k
            n.l_seen = len(pool)
        return n.l_val

    def ub(self, n: Node) -> float:
        """Sawtooth over the corner values and the points at x."""
        x, b, ver = n.x, n.b, self.u_ver[n.x]
        if n.u_ver != ver:
            n.u_val, n.u_seen, n.u_ver = float(self.corner[x] @ b), 0, ver
        k = len(self.pts[x])
        if n.u_seen < k:
            # min over the point's support of b / point; fmin skips the 0 * inf (off support)
            ratio = np.fmin.reduce(self.pt_inv[x][n.u_seen:] * b, axis=1)
            best = float((self.pt_gap[x][n.u_seen:] * ratio).min())
            if best < 0:
                n.u_val = min(n.u_val, float(self.corner[x] @ b) + best)
            n.u_seen = k
        return n.u_val

    # --- tree -------------------------------------------------------------------
    def node(self, x, b) -> Node:
        key = (x, np.round(b, 12).tobytes())
        n = self.nodes.get(key)
        if n is None:
            n = Node(x, b)
            self.nodes[key] = n
            self.nodes_at.setdefault(x, []).append(n)
        return n

    def expand(self, n: Node):
        if n.children is not None:
            return
        n.children = []
        for a in range(self.m.n_a):
            n.children.append([(s.branch, s.p, self.node(s.x2, s.b)) for s in self.dyn.successors(n.x, n.b, a)])

    def q_values(self, n: Node):
        """Upper and lower Q per action from the children's current bounds."""
        self.expand(n)
        r = self.m.reward[:, n.x, :] @ n.b
        qu = r.copy()
        ql = r.copy()
        for a, kids in enumerate(n.children):
            for _, p, c in kids:
                qu[a] += self.g * p * self.ub(c)
                ql[a] += self.g * p * self.lb(c)
        return qu, ql

    def backup(self, n: Node):
        """Point-based backup of both bounds at n."""
        self.expand(n)
        m, x, b = self.m, n.x, n.b
        best_val, best_vec, best_a = -np.inf, None, 0
        qu = np.empty(m.n_a)
        for a, kids in enumerate(n.children):
            vec = m.reward[a, x, :].copy()
            u = float(vec @ b)
            for br, p, c in kids:
                self.lb(c)
                vec += self.g * br.back(self.alphas[c.x][c.l_idx])
                u += self.g * p * self.ub(c)
            branches = self.dyn.branches(a, x)
            if len(kids) < len(branches):
                # Successors impossible at b still count at the hidden values outside its
                # support: without them the vector would not bound the value there.
                seen = {id(br) for br, _, _ in kids}
                for br in branches:
                    if id(br) not in seen:
                        vec += self.g * br.back(self.unseen_alpha(br))
            qu[a] = u
            val = float(vec @ b)
            if val > best_val + 1e-12:
                best_val, best_vec, best_a = val, vec, a
        gain = 0.0
        old_l = self.lb(n)
        if best_val > old_l + 1e-10:
            gain = best_val - old_l
            self.alphas[x] = np.vstack([self.alphas[x], best_vec])
            self.alpha_act[x] = np.append(self.alpha_act[x], best_a)
        new_u = float(qu.max())
        old_u = self.ub(n)
        if new_u < old_u - 1e-10:
            gain = max(gain, old_u - new_u)
            self.add_point(x, b, new_u)
        self.backups += 1
        return gain

    def unseen_alpha(self, br: Branch) -> np.ndarray:
        """A vector to follow a successor that has no belief in the tree: any vector of
        the pool keeps the backup valid; this one is best for what arrives from all y."""
        pool = self.alphas[br.x2]
        if br.reach is None:
            br.reach = br.forward(np.ones(self.m.n_y))
        return pool[int((pool @ br.reach).argmax())]

    def add_point(self, x: int, b: np.ndarray, value: float):
        """A new upper-bound value at b: a corner value when b is a corner, else a point."""
        supp = np.flatnonzero(b > 0)
        if len(supp) == 1:
            self.corner[x, supp[0]] = min(self.corner[x, supp[0]], value)
            self.u_ver[x] += 1
            self.pt_gap[x] = self.pt_val[x] - self.pts[x] @ self.corner[x]
        else:
            inv = np.full(len(b), np.inf)
            inv[supp] = 1.0 / b[supp]
            self.pts[x] = np.vstack([self.pts[x], b])
            self.pt_inv[x] = np.vstack([self.pt_inv[x], inv])
            self.pt_val[x] = np.append(self.pt_val[x], value)
            self.pt_gap[x] = np.append(self.pt_gap[x], value - float(b @ self.corner[x]))

    def prune(self, final: bool = False):
        """Keep, per x with tree nodes, the vectors that are best at some node belief, and
        the upper-bound points that are below the sawtooth of the others. Each set is
        pruned when it has grown by half since its last prune, and all at the end."""
        for x in range(self.m.n_x):
            if len(self.pts[x]) > self.pts_next_prune[x]:
                self.prune_points(x)
        for x, ns in self.nodes_at.items():
            pool = self.alphas[x]
            if len(pool) <= max(1, self.alphas_next_prune[x] if not final else 0):
                continue
            beliefs = np.array([n.b for n in ns])
            keep = np.flatnonzero(np.bincount(np.argmax(beliefs @ pool.T, axis=1), minlength=len(pool)))
            if len(keep) < len(pool):
                self.alphas[x] = pool[keep]
                self.alpha_act[x] = self.alpha_act[x][keep]
                self.l_ver[x] += 1
            # a prune costs every node at x its cached bound: wait for the pool to grow again
            self.alphas_next_prune[x] = max(len(keep) + 10, int(len(keep) * 1.5))

    def prune_points(self, x: int):
        """Drop, one by one, each point whose value the remaining points' sawtooth already
        gives at its belief (as ZMDP and APPL do). Fewer points only raise the sawtooth, so
        it stays an upper bound; nodes keep their cached values, which are no looser."""
        pts, inv, gap, c = self.pts[x], self.pt_inv[x], self.pt_gap[x], self.corner[x]
        keep = np.ones(len(pts), dtype=bool)
        for i in range(len(pts)):
            keep[i] = False
            b = pts[i]
            others = np.fmin.reduce(inv[keep] * b, axis=1) * gap[keep]
            below = float(c @ b) + min(0.0, float(others.min()) if len(others) else 0.0)
            keep[i] = self.pt_val[x][i] < below - 1e-10
        if not keep.all():
            # a node that had seen the first s points has now seen the kept ones among them
            seen_map = np.concatenate([[0], np.cumsum(keep)])
            for n in self.nodes_at.get(x, ()):
                if n.u_ver == self.u_ver[x]:
                    n.u_seen = int(seen_map[n.u_seen])
            self.pts[x], self.pt_inv[x] = pts[keep], inv[keep]
            self.pt_val[x], self.pt_gap[x] = self.pt_val[x][keep], gap[keep]
        self.pts_next_prune[x] = max(len(self.pts[x]) + 50, int(len(self.pts[x]) * 1.5))

    # --- search -------------------------------------------------------------------
    def root_bounds(self):
        lb = sum(p * self.lb(n) for p, n in self.roots)
        ub = sum(p * self.ub(n) for p, n in self.roots)
        return lb, ub

    def trial(self):
        """One SARSOP sample from the initial belief, then backups along the path."""
        g = self.g
        lb, ub = self.root_bounds()
        # Each trial aims at a fraction of the current gap, not at the final precision,
        # as APPL does: deep trials toward a tiny target waste backups early on.
        eps = TRIAL_IMPROVEMENT * (ub - lb)
        L, U = lb, lb + eps
        # the initial x is a chance node without reward or discount
        if len(self.roots) == 1:
            p0, n = self.roots[0]
        else:
            gaps = [p * (self.ub(n) - self.lb(n) - eps) for p, n in self.roots]
            k = int(np.argmax(gaps))
            p0, n = self.roots[k]
            rest_l = sum(p * self.lb(q) for i, (p, q) in enumerate(self.roots) if i != k)
            rest_u = sum(p * self.ub(q) for i, (p, q) in enumerate(self.roots) if i != k)
            L, U = (L - rest_l) / p0, (U - rest_u) / p0
        path = []
        t = 0
        while t < self.max_depth:
            u_n, l_n = self.ub(n), self.lb(n)
            thresh = eps * g ** (-t)
            if u_n <= max(U, l_n + thresh) or u_n - l_n <= 1e-12:
                break
            qu, ql = self.q_values(n)
            qlmax = float(ql.max())
            L2 = max(L, qlmax)
            U2 = max(U, qlmax + thresh)
            a = int(np.argmax(qu))
            kids = n.children[a]
            if not kids:
                break
            next_thresh = eps * g ** (-(t + 1))
            scores = np.array([p * (self.ub(c) - self.lb(c) - next_thresh)
                               for _, p, c in kids])
            ties = np.flatnonzero(scores >= scores.max() - 1e-12)
            k = int(ties[0] if len(ties) == 1 else self.rng.choice(ties.tolist()))  # the seed breaks ties
            _, pk, child = kids[k]
            r = float(self.m.reward[a, n.x, :] @ n.b)
            sl = sum(p * self.lb(c) for i, (_, p, c) in enumerate(kids) if i != k)
            su = sum(p * self.ub(c) for i, (_, p, c) in enumerate(kids) if i != k)
            L = (L2 - r - g * sl) / (g * pk)
            U = (U2 - r - g * su) / (g * pk)
            path.append(n)
            n = child
            t += 1
        path.append(n)
        # A trial may go round a cycle of beliefs (the threshold grows with depth until a
        # branch off the cycle wins). Each belief is backed up once, deepest first; the
        # beliefs met more than once are then backed up together until their bounds settle,
        # which is what going round the cycle again would have done.
        seen, order, repeated = set(), [], {}
        for node in reversed(path):
            if id(node) in seen:
                repeated[id(node)] = node
                continue
            seen.add(id(node))
            order.append(node)
        for node in order:
            self.backup(node)
        settle = self.eps * (1 - g) / 10
        for _ in range(self.max_depth if repeated else 0):
            if max(self.backup(node) for node in repeated.values()) < settle:
                break
        self.trials += 1

    def solve(self) -> Result:
        """SIGINT or SIGTERM ends the solve after the trial under way (during set-up, at
        the next iteration of the bounds), as APPL does on Ctrl-C, and the policy so far
        is still returned; a second signal aborts (signals.py)."""
        with stop_requests() as self.stop:
            with np.errstate(invalid="ignore"):  # 0 * inf in the sawtooth: skipped by fmin
                return self._solve()

    def _solve(self) -> Result:
        self.t0 = t0 = time.process_time()
        self._init_bounds()
        self.roots = [(p, self.node(x, b)) for p, x, b in roots(self.m)]
        say = self.progress or (lambda s: None)
        say(RULE); say(HEADER); say(RULE)
        lb, ub = self.root_bounds()
        say(_row(time.process_time() - t0, 0, 0, lb, ub, self.n_alphas(), len(self.nodes)))
        last_row = 0
        reason = "target precision reached"
        while ub - lb > self.eps:
            halt = self.halted()
            if halt:
                reason = halt
                break
            self.trial()
            if self.trials % 20 == 0:
                self.prune()
            lb, ub = self.root_bounds()
            if self.backups - last_row >= 50:
                last_row = self.backups
                say(_row(time.process_time() - t0, self.trials, self.backups, lb, ub,
                         self.n_alphas(), len(self.nodes)))
        self.prune(final=True)
        lb, ub = self.root_bounds()
        elapsed = time.process_time() - t0
        say(RULE)
        say(_row(elapsed, self.trials, self.backups, lb, ub, self.n_alphas(), len(self.nodes)))
        say(RULE)
        return Result(self.policy(), lb, ub, reason, elapsed, self.trials, self.backups)

    def n_alphas(self) -> int:
        return int(sum(len(a) for a in self.alphas))

    def policy(self) -> Policy:
        vecs = np.vstack(self.alphas)
        acts = np.concatenate(self.alpha_act)
        xs = np.concatenate([np.full(len(a), x) for x, a in enumerate(self.alphas)])
        return Policy(vecs, acts, xs, self.m.n_x, self.m.name)


def _undominated(vecs: np.ndarray) -> np.ndarray:
    """Mask of vectors not pointwise dominated by another (first of equals kept)."""
    n = len(vecs)
    keep = np.ones(n, dtype=bool)
    for i in range(n):
        for j in range(n):
            if i != j and keep[j] and np.all(vecs[j] >= vecs[i]) and (np.any(vecs[j] > vecs[i]) or j < i):
                keep[i] = False
                break
    return keep


def solve(model: Model, precision: float = 1e-3, timeout: float | None = None,
          progress=None, seed: int = 0) -> Result:
    from .limits import check_value_bound
    check_value_bound(model.meta.get("source", model.name), model.reward, model.discount)
    res = Sarsop(model, precision, timeout, progress, seed).solve()
    if not (math.isfinite(res.lower) and math.isfinite(res.upper) and np.isfinite(res.policy.vectors).all()):
        from .errors import SolverError  # never written: a policy of inf or nan is no policy
        raise SolverError(f"{model.name}: the solver's bounds are not finite ({res.lower}, {res.upper})")
    return res
