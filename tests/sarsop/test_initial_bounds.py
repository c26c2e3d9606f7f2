"""The solver's initial bounds (sarsop/initial.py) against exact values on small random
models: blind policies solved as linear systems, the MDP by value iteration to
convergence; the fast informed bound between the best blind value and the MDP's.
Deterministic actions take the doubling path, the others a linear solve on small models
(iteration above initial.DENSE_SOLVE states), and FIB is found by policy iteration on
small models (iterated above initial.FIB_SOLVE); a stop at once must still leave valid bounds."""
import numpy as np
import pytest

from momdp_gen.model import Model, Transition, Var
from momdp_gen.sarsop import initial


def random_model(seed: int, n_x: int, n_y: int, n_a: int, deterministic: bool, g: float = 0.95) -> Model:
    rng = np.random.default_rng(seed)
    n = n_x * n_y
    trans = []
    for a in range(n_a):
        if deterministic or a % 2 == 0:  # a mix when not all deterministic
            dst = rng.integers(0, n, n)
            src, p = np.arange(n), np.ones(n)
        else:
            k = 3
            src = np.repeat(np.arange(n), k)
            dst = rng.integers(0, n, n * k)
            p = rng.random(n * k)
            p /= np.bincount(src, weights=p)[src]
        trans.append(Transition.from_arrays(src // n_y, src % n_y, dst // n_y, dst % n_y, p, n_y, n_x))
    var = lambda name, k: Var(name, tuple(f"{name}{i}" for i in range(k)))  # noqa: E731
    obs = rng.random((n_a, n_x, n_y, 2))
    obs /= obs.sum(axis=3, keepdims=True)
    initial_b = np.full((n_x, n_y), 1.0 / n)
    return Model((var("x", n_x),), (var("y", n_y),), (var("a", n_a),), (var("o", 2),), g, initial_b,
                 trans, rng.normal(size=(n_a, n_x, n_y)) * 5, obs)


def dense(m: Model, a: int) -> np.ndarray:
    t = m.transitions[a]
    P = np.zeros((m.n_states, m.n_states))
    np.add.at(P, (t.x * m.n_y + t.y, t.x2 * m.n_y + t.y2), t.p)
    return P


@pytest.mark.parametrize("solve", [True, False], ids=["solved", "iterated"])
@pytest.mark.parametrize("deterministic", [True, False])
@pytest.mark.parametrize("seed", range(4))
def test_bounds_bracket_the_exact_values(seed, deterministic, solve, monkeypatch):
    if not solve:
        monkeypatch.setattr(initial, "DENSE_SOLVE", 0)
        monkeypatch.setattr(initial, "FIB_SOLVE", 0)
    m = random_model(seed, 3, 4, 3, deterministic)
    g, n = m.discount, m.n_states
    r = m.reward.reshape(m.n_a, -1)
    Ps = [dense(m, a) for a in range(m.n_a)]
    blind = np.array([np.linalg.solve(np.eye(n) - g * Ps[a], r[a]) for a in range(m.n_a)])
    v = np.zeros(n)
    for _ in range(3000):  # to convergence: g^3000 is 0 in double precision
        v = np.max([r[a] + g * Ps[a] @ v for a in range(m.n_a)], axis=0)
    tol = 1e-6
    fd = initial.FlatDynamics(m)
    low = initial.blind_lower(fd, tol)
    assert np.all(low <= blind + 1e-9)
    assert np.max(blind - low) < 1e-3  # and close: exact by doubling, or iterated to tol
    up = initial.mdp_upper(fd, low.max(axis=0), tol)
    assert np.all(up >= v - 1e-9) and np.max(up - v) < 1e-3
    fib = initial.fib_upper(m, fd, up, tol)
    # FIB bounds the POMDP's value: at most the MDP's, at least any blind policy's
    assert np.all(fib <= up + 1e-9) and np.all(fib >= blind.max(axis=0) - 1e-9)


def test_a_blind_policy_at_discount_0999_is_exact_on_a_small_model():
    """aloha-10max (30 states, discount 0.999): 5,000 sweeps left its best blind value at
    515.22 against the exact 518.24, and every later lower bound below with it."""
    m = random_model(3, 1, 30, 3, deterministic=False, g=0.999)
    n, r = m.n_states, m.reward.reshape(m.n_a, -1)
    blind = np.array([np.linalg.solve(np.eye(n) - m.discount * dense(m, a), r[a]) for a in range(m.n_a)])
    low = initial.blind_lower(initial.FlatDynamics(m), 1e-7)
    stochastic = [a for a in range(m.n_a) if a % 2]
    assert np.all(low <= blind + 1e-9) and np.max(np.abs(blind - low)[stochastic]) < 1e-6


@pytest.mark.parametrize("seed", range(3))
def test_fib_by_policy_iteration_is_the_fixed_point(seed, monkeypatch):
    """At discount 0.999 the iterated bound stops short of FIB's fixed point; policy
    iteration reaches it: never above the iterated bound, and within 1e-6 of its own image."""
    m = random_model(seed, 2, 5, 3, deterministic=False, g=0.999)
    fd = initial.FlatDynamics(m)
    up = initial.mdp_upper(fd, initial.blind_lower(fd, 1e-7).max(axis=0), 1e-7)
    solved = initial.fib_upper(m, fd, up, 1e-7)
    monkeypatch.setattr(initial, "FIB_SOLVE", 0)
    iterated = initial.fib_upper(m, fd, up, 1e-7)
    again = initial.fib_upper(m, fd, solved, 1e-7)  # one more round of iteration from it
    assert np.all(solved <= iterated + 1e-9)
    assert np.max(np.abs(again - solved)) < 1e-6


@pytest.mark.parametrize("deterministic", [True, False])
def test_a_stop_at_once_leaves_valid_bounds(deterministic):
    m = random_model(7, 2, 5, 4, deterministic)
    g, n = m.discount, m.n_states
    r = m.reward.reshape(m.n_a, -1)
    Ps = [dense(m, a) for a in range(m.n_a)]
    blind = np.array([np.linalg.solve(np.eye(n) - g * Ps[a], r[a]) for a in range(m.n_a)])
    v = np.zeros(n)
    for _ in range(3000):
        v = np.max([r[a] + g * Ps[a] @ v for a in range(m.n_a)], axis=0)
    fd = initial.FlatDynamics(m)
    stop = lambda: True  # noqa: E731
    low = initial.blind_lower(fd, 1e-6, stop)
    assert np.all(low <= blind + 1e-9)
    up = initial.mdp_upper(fd, low.max(axis=0), 1e-6, stop)
    assert np.all(up >= v - 1e-9)
    assert np.all(initial.fib_upper(m, fd, up, 1e-6, stop) >= blind.max(axis=0) - 1e-9)


@pytest.mark.parametrize("deterministic", [True, False])
def test_fib_summed_in_runs_is_fib_summed_part_by_part(deterministic, monkeypatch):
    """The small (a, o) parts of one a are summed as runs (initial._fib_runs): the same
    numbers, bit for bit, as each part summed alone."""
    monkeypatch.setattr(initial, "FIB_SOLVE", 0)
    m = random_model(11, 3, 6, 3, deterministic)
    fd = initial.FlatDynamics(m)
    up = initial.mdp_upper(fd, initial.blind_lower(fd, 1e-7).max(axis=0), 1e-7)
    made = []
    runs_of = initial._fib_runs
    monkeypatch.setattr(initial, "_fib_runs", lambda *a: made.append(runs_of(*a)) or made[-1])
    in_runs = initial.fib_upper(m, fd, up, 1e-7)
    assert any(isinstance(p, initial._Run) for parts in made[0] for p in parts)
    monkeypatch.setattr(initial, "FIB_LIFTED", -1)  # every part alone
    alone = initial.fib_upper(m, fd, up, 1e-7)
    assert not any(isinstance(p, initial._Run) for parts in made[1] for p in parts)
    assert np.array_equal(in_runs, alone)
