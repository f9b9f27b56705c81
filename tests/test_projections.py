import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from vfkit.fixtures import complement_projector, oblique_projector, orthogonal_projector

finite = st.floats(-10, 10, allow_nan=False, allow_infinity=False)


@st.composite
def full_rank(draw):
    n = draw(st.sampled_from([3, 6]))
    r = draw(st.integers(1, n - 1))
    X = draw(arrays(np.float64, (n, r), elements=finite))
    s = np.linalg.svd(X, compute_uv=False)
    from hypothesis import assume

    assume(s[-1] > 1e-3 * max(1.0, s[0]))
    return X


@given(full_rank())
def test_orthogonal_projector_is_idempotent_symmetric_and_fixes_span(X):
    P = orthogonal_projector(X)
    assert np.allclose(P @ P, P, atol=1e-9)  # Theorem 1
    assert np.allclose(P, P.T, atol=1e-12)  # Theorem 2
    assert np.allclose(P @ X, X, atol=1e-8)
    assert np.linalg.matrix_rank(P, tol=1e-8) == X.shape[1]


@given(full_rank())
def test_complement_adds_to_identity_and_annihilates_span(X):
    P = orthogonal_projector(X)
    Pt = complement_projector(X)
    assert np.allclose(P + Pt, np.eye(X.shape[0]), atol=1e-12)
    assert np.allclose(Pt @ X, 0.0, atol=1e-8)  # Theorem 4
    assert np.allclose(P @ Pt, 0.0, atol=1e-9)


@given(full_rank(), st.integers(0, 2**31 - 1))
def test_oblique_projector_is_idempotent_onto_span(X, seed):
    n = X.shape[0]
    A = np.random.default_rng(seed).normal(size=(n, n))
    Phi = A @ A.T + n * np.eye(n)
    P = oblique_projector(X, Phi)
    assert np.allclose(P @ P, P, atol=1e-8)
    assert np.allclose(P @ X, X, atol=1e-8)
    # y − Py is Φ⁻¹-orthogonal to span(X): Xᵀ Φ⁻¹ (y − P y) = 0
    y = np.random.default_rng(seed + 1).normal(size=n)
    assert np.allclose(X.T @ np.linalg.solve(Phi, y - P @ y), 0.0, atol=1e-8)


def test_oblique_with_identity_weight_is_orthogonal():
    X = np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 2.0]])
    assert np.allclose(oblique_projector(X, np.eye(3)), orthogonal_projector(X))


def test_plane_projector_matches_hand_result():
    X = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    assert np.allclose(orthogonal_projector(X), np.diag([1.0, 1.0, 0.0]))


def test_rank_deficient_basis_is_refused():
    X = np.array([[1.0, 2.0], [2.0, 4.0], [0.0, 0.0]])
    with pytest.raises(ValueError, match="rank-deficient"):
        orthogonal_projector(X)


def test_phi_must_be_spd():
    X = np.eye(3)[:, :2]
    with pytest.raises(ValueError, match="not symmetric"):
        oblique_projector(X, np.array([[1.0, 1.0, 0], [0, 1.0, 0], [0, 0, 1.0]]))
    with pytest.raises(ValueError, match="not positive definite"):
        oblique_projector(X, np.diag([1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match="shape"):
        oblique_projector(X, np.eye(2))
