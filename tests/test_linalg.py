import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import ccd
from ccd.linalg import check_stabilizable, controllable_decomposition, dlqr, lqr_gain_function
from ccd.model.plant import linearize
from tests.strategies import dual_tank_points, matrices, unit_floats

PROBLEM = ccd.problems.get("dual_tank")
X_SCALE = np.array([1.0, 1.0, 5.0, 40.0, 40.0])
U_SCALE = np.array([0.1, 0.3])


@given(dual_tank_points(PROBLEM))
def test_dual_tank_has_four_controllable_states_and_total_mass_uncontrollable(maps, point):
    x, u, d, p = point
    # Keep the loop flowing (m_m > m_e) and T_c != T_r: at m_m = m_e and T_c = T_r the T_r mode
    # genuinely loses controllability (tested separately below).
    u = np.array([max(u[0], 0.005), max(u[1], 0.02)])
    x = x.copy()
    if abs(x[3] - x[4]) < 0.5:
        x[4] = x[3] + 1.0 if x[3] < 40 else x[3] - 1.0
    lin = linearize(maps["lin"], x, u, d, p)
    dec = controllable_decomposition(lin.A, lin.B, X_SCALE, U_SCALE)
    assert dec.n_controllable == 4
    v = dec.uncontrollable_left[0]
    v = v * np.sign(v[0])
    assert np.allclose(v, np.array([1, 1, 0, 0, 0]) / np.sqrt(2), atol=1e-8)
    # the decomposition is what it says: zero blocks below the controllable part
    At = dec.T_inv @ lin.A @ dec.T
    Bt = dec.T_inv @ lin.B
    assert np.max(np.abs(At[4:, :4])) < 1e-9 * np.abs(At).max()
    assert np.max(np.abs(Bt[4:])) < 1e-9 * np.abs(Bt).max()


def test_t_r_loses_controllability_at_zero_loop_flow(maps):
    # m_f + m_r = m_e and T_c = T_r: nothing moves T_r (dT_r/dt = 0 for every input change
    # to first order is false, but its mode decouples); the staircase must see fewer states.
    d = np.array([4.0, 0.0, 2.2e-3])
    x = np.array([0.3, 0.1, 47.0, 30.0, 30.0])
    u = np.array([0.0, 2.2e-3])
    lin = linearize(maps["lin"], x, u, d, np.array([5, 5, 20, 4.5]))
    dec = controllable_decomposition(lin.A, lin.B, X_SCALE, U_SCALE)
    assert dec.n_controllable < 5


@st.composite
def systems_with_uncontrollable_block(draw):
    """(A, B) with a known controllable dimension n_c in a badly scaled, non-orthogonal basis.

    In the decomposed coordinates (A_t, B_t) = ([[A_cc, A_cu], [0, A_uu]], [[B_c], [0]]) and
    (A_cc, B_c) is controllable by construction: A_cc upper Hessenberg with its subdiagonal in
    [0.5, 1] and B_c's first column 0.5..1 times e_1 (the staircase form of a controllable
    pair, made general by the orthogonal factor of the change of basis); every other entry in
    [-1, 1]. x = T x_t with T = S Q (I + 0.3 U): S diagonal 10^(-2..2), Q orthogonal, U
    strictly upper triangular.
    """
    n_c = draw(st.integers(1, 4))
    n_u = draw(st.integers(0, 3))
    m = draw(st.integers(1, 2))
    n = n_c + n_u
    Acc = np.triu(draw(matrices(n_c, n_c)), -1)
    idx = np.arange(1, n_c)
    Acc[idx, idx - 1] = draw(arrays(np.float64, n_c - 1, elements=unit_floats(0.5, 1.0)))
    Bc = np.zeros((n_c, m))
    Bc[0, 0] = draw(unit_floats(0.5, 1.0))
    Bc[:, 1:] = draw(matrices(n_c, m - 1))
    Acu = draw(matrices(n_c, n_u))
    Auu = draw(matrices(n_u, n_u))
    At = np.block([[Acc, Acu], [np.zeros((n_u, n_c)), Auu]])
    Bt = np.vstack([Bc, np.zeros((n_u, m))])
    # a well-conditioned but non-orthogonal change of basis, and badly scaled states
    Q, _ = np.linalg.qr(draw(matrices(n, n)))
    S = np.diag(10.0 ** draw(arrays(np.float64, n, elements=unit_floats(-2.0, 2.0))))
    T = S @ Q @ (np.eye(n) + 0.3 * np.triu(draw(matrices(n, n)), 1))
    A = T @ At @ np.linalg.inv(T)
    B = T @ Bt
    return A, B, n_c, T[:, :n_c], np.diag(S)


@given(systems_with_uncontrollable_block())
def test_staircase_recovers_known_controllable_dimension(system):
    A, B, n_c, basis, scale = system
    dec = controllable_decomposition(A, B, x_scale=scale)
    assert dec.n_controllable == n_c
    # same subspace: projecting the true basis on the found one loses nothing
    Qf, _ = np.linalg.qr(dec.controllable_basis / scale[:, None])
    Qt, _ = np.linalg.qr(basis / scale[:, None])
    assert np.linalg.norm(Qt - Qf @ (Qf.T @ Qt)) < 1e-6


def test_dlqr_matches_riccati_and_stabilises():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(3, 3))
    B = rng.normal(size=(3, 1))
    K, P = dlqr(A, B, np.eye(3), np.eye(1))
    assert np.max(np.abs(np.linalg.eigvals(A - B @ K))) < 1
    # P solves the DARE
    res = A.T @ P @ A - P - A.T @ P @ B @ np.linalg.solve(1 + B.T @ P @ B, B.T @ P @ A) + np.eye(3)
    assert np.max(np.abs(res)) < 1e-8 * np.abs(P).max()


def test_unstabilisable_pair_raises_a_clear_error():
    A = np.diag([0.5, 1.2])
    B = np.array([[1.0], [0.0]])
    with pytest.raises(ccd.NotStabilizableError, match=r"not stabilisable.*1\.2"):
        dlqr(A, B, np.eye(2), np.eye(1))
    # stable uncontrollable mode is fine
    check_stabilizable(np.diag([1.5, 0.3]), B)


def test_decomposition_rejects_bad_shapes():
    with pytest.raises(ccd.ProblemDefinitionError, match="shape"):
        controllable_decomposition(np.eye(2), np.ones((3, 1)))
    with pytest.raises(ccd.ProblemDefinitionError, match="positive"):
        controllable_decomposition(np.eye(2), np.ones((2, 1)), x_scale=[1, -1])


# A drawn A_cc may be singular (a sampled plant's never is): SB02OD's pencil then has infinite
# eigenvalues, which slycot reports by dividing by their beta = 0 (RuntimeWarnings)
@pytest.mark.filterwarnings("ignore::RuntimeWarning:slycot.synthesis")
@given(systems_with_uncontrollable_block())
def test_doubling_gain_equals_slicot_lqr_and_detects_a_broken_decomposition(system):
    A, B, n_c, _, scale = system
    n, m = B.shape
    u_scale = np.ones(m)
    dec = controllable_decomposition(A, B, x_scale=scale)
    Q, R = np.diag(1 / scale**2), np.eye(m)
    fn = lqr_gain_function(n, m, n_c, Q, R, scale, u_scale)
    K, res, coupling = (np.array(v) for v in fn(A, B, dec.T, dec.T_inv))
    res, coupling = res.item(), coupling.item()
    A_cc, _, _, B_c = dec.blocks(A, B)
    T_c = dec.T[:, :n_c]
    K_c, _ = dlqr(A_cc, B_c, T_c.T @ Q @ T_c, R, check=False)
    K_ref = -K_c @ dec.T_inv[:n_c]
    assert res < 1e-10
    assert np.max(np.abs(K - K_ref)) <= 1e-8 * (1 + np.max(np.abs(K_ref)))
    assert coupling <= 1e-9  # the staircase's own decomposition holds
    if n > n_c:  # couple the uncontrollable block to the inputs: the decomposition breaks
        B2 = B + 1e-3 * np.linalg.norm(B) * dec.T[:, n_c:n_c + 1] @ np.ones((1, m))
        assert float(fn(A, B2, dec.T, dec.T_inv)[2]) > 1e-6
