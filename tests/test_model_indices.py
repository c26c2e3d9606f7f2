"""A model's indices are int32 (24 bytes a non-zero instead of 40: issue 25's scale), and
every key that combines two of them is made in int64, so none wraps around."""
import numpy as np

from momdp_gen.model import Model, Transition, Var
from momdp_gen.sarsop import initial


def ring(n_x: int, n_y: int) -> Model:
    """x -> x + 1 (mod n_x) with y kept, one action: a model where x nX passes 2^31."""
    x, y = np.divmod(np.arange(n_x * n_y), n_y)
    t = Transition.from_arrays(x, y, (x + 1) % n_x, y, np.ones(len(x)), n_y, n_x)
    initial = np.zeros((n_x, n_y))
    initial[0] = 1 / n_y
    reward = np.zeros((1, n_x, n_y))
    reward[0, n_x - 1] = 1.0
    return Model(x_vars=(Var("x", tuple(f"s{i}" for i in range(n_x))),), y_vars=(Var("y", ("a", "b")),),
                 action_vars=(Var("act", ("go",)),), obs_vars=(), discount=0.5, initial=initial,
                 transitions=[t], reward=reward)


def test_indices_are_int32_and_the_combined_keys_do_not_wrap():
    n_x = 50_000  # (x nY + y) nX reaches 5e9: past int32
    m = ring(n_x, 2)
    t = m.transitions[0]
    assert {a.dtype for a in (t.x, t.y, t.x2, t.y2)} == {np.dtype(np.int32)} and t.p.dtype == np.float64
    assert np.array_equal(t.x2, (t.x + 1) % n_x) and np.array_equal(t.y, t.y2)
    fx = m.x_factor()
    assert np.array_equal(fx["x2"], (fx["x"] + 1) % n_x) and fx["x"][-1] == n_x - 1 and np.all(fx["p"] == 1.0)
    # the flat dynamics' states x nY + y and the MDP bound over them: 0.5^k before the reward at n_x - 1
    v = initial.mdp_upper(initial.FlatDynamics(m), np.zeros(m.n_states), 1e-12)
    assert v[(n_x - 1) * 2] == 1.0 and v[(n_x - 2) * 2 + 1] == 0.5 and 0 <= v[0] < 1e-12


def test_a_transition_sums_duplicates_whatever_the_input_types():
    t = Transition.from_arrays([3, 3, 0], np.array([1, 1, 0], dtype=np.uint8), [2.0, 2.0, 1.0], [0, 0, 1],
                               [0.25, 0.25, 1.0], 2, 4)
    assert (t.x.tolist(), t.y.tolist(), t.x2.tolist(), t.y2.tolist(), t.p.tolist()) == \
        ([0, 3], [0, 1], [1, 2], [1, 0], [1.0, 0.5])
