"""Field geometry and the cosine basis: orthonormality, gradients, exact segment integrals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rover_agent.control import Basis, Field
from rover_agent.control.basis import ROVER_K, largest_team, modes_for_team

GL_NODES, GL_WEIGHTS = np.polynomial.legendre.leggauss(64)


def box_quadrature(lengths: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Tensor Gauss-Legendre nodes (n, 2) and weights (n,) over the box; exact for our modes."""
    xs = 0.5 * lengths[0] * (GL_NODES + 1)
    ys = 0.5 * lengths[1] * (GL_NODES + 1)
    wx = 0.5 * lengths[0] * GL_WEIGHTS
    wy = 0.5 * lengths[1] * GL_WEIGHTS
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    return np.stack([X.ravel(), Y.ravel()], -1), np.outer(wx, wy).ravel()


def test_field_keeps_real_aspect_ratio_and_round_trips() -> None:
    # ~0.002 deg of longitude at 42 N is ~165 m; 0.001 deg of latitude is ~111 m.
    f = Field(42.0, -87.7, 42.001, -87.698)
    L1, L2 = f.lengths
    assert L1 == pytest.approx(165.6, abs=0.5)
    assert L2 == pytest.approx(111.1, abs=0.3)
    pts = np.array([[0.0, 0.0], [L1, L2], [12.5, 80.25]])
    back = f.to_local(*f.to_geodetic(pts).T)
    np.testing.assert_allclose(back, pts, atol=1e-6)
    np.testing.assert_allclose(f.to_geodetic([0.0, 0.0]), [42.0, -87.7], atol=1e-12)
    assert f.contains(pts).all()
    assert not f.contains([[-0.1, 5.0], [5.0, L2 + 0.1]]).any()


def test_one_point_in_floats_is_the_array_conversion() -> None:
    """``Field.projector`` (what a rover's tick, its peers and the simulated vehicle use for
    one point) gives what the array conversions give, both ways, near the field and 30 km out."""
    f = Field(42.0, -87.7, 42.001, -87.698)
    g = f.projector
    rng = np.random.default_rng(3)
    for x, y in rng.uniform(-30_000.0, 30_000.0, (200, 2)):
        lat, lon = g.to_geodetic(float(x), float(y))
        np.testing.assert_allclose((lat, lon), f.to_geodetic([x, y]), rtol=0, atol=1e-11)
        np.testing.assert_allclose(g.to_local(lat, lon), f.to_local(lat, lon), rtol=0, atol=1e-6)
    L1, L2 = f.lengths
    for x, y in rng.uniform(0.0, 1.0, (50, 2)) * (L1, L2):  # on the field the round trip is exact
        np.testing.assert_allclose(g.to_local(*g.to_geodetic(float(x), float(y))), (x, y), rtol=0, atol=1e-6)


@pytest.mark.parametrize(
    "corners, needle",
    [
        ((42.0, -87.7, 41.9, -87.6), "north"),
        ((42.0, -87.7, 42.1, -87.8), "east"),
        ((95.0, 0.0, 96.0, 1.0), "latitude"),
        ((float("nan"), 0.0, 1.0, 1.0), "finite"),
        ((0.0, 0.0, 1.0, 1.0), "exceeds"),
    ],
)
def test_field_rejects_bad_corners(corners: tuple[float, ...], needle: str) -> None:
    with pytest.raises(ValueError, match=needle):
        Field(*corners)


def test_basis_is_orthonormal_over_a_non_square_box() -> None:
    basis = Basis((120.0, 45.0), K=10)
    pts, w = box_quadrature(basis.lengths)
    F = basis.values(pts).reshape(len(pts), -1)  # (n, K*K)
    gram = F.T @ (F * w[:, None])
    np.testing.assert_allclose(gram, np.eye(100), atol=1e-10)


def test_lambda_is_taken_on_the_wavenumber() -> None:
    square = Basis((50.0, 50.0), K=4)
    k1, k2 = np.meshgrid(np.arange(4), np.arange(4), indexing="ij")
    np.testing.assert_allclose(square.lam, (1 + k1**2 + k2**2) ** -1.5)
    # North side half as long: its k-th mode oscillates twice as fast, so it weighs as 2k.
    wide = Basis((200.0, 100.0), K=4)
    assert wide.lam[0, 1] == pytest.approx(5.0**-1.5)
    assert wide.lam[2, 1] == pytest.approx((1 + 4 + 4) ** -1.5)


def test_gradients_match_finite_differences_with_the_1_over_L_factor() -> None:
    basis = Basis((80.0, 30.0), K=6)
    x = np.array([[13.7, 21.2], [79.0, 0.5], [40.0, 15.0]])
    eps = 1e-6
    fd = np.stack(
        [
            (basis.values(x + [eps, 0]) - basis.values(x - [eps, 0])) / (2 * eps),
            (basis.values(x + [0, eps]) - basis.values(x - [0, eps])) / (2 * eps),
        ],
        axis=-1,
    )
    np.testing.assert_allclose(basis.gradients(x), fd, rtol=1e-6, atol=1e-9)
    w = np.random.default_rng(0).normal(size=basis.shape)
    np.testing.assert_allclose(
        basis.weighted_gradient(x, w), np.einsum("ij,nijd->nd", w, basis.gradients(x)), atol=1e-12
    )


def test_segment_integral_is_exact() -> None:
    basis = Basis((100.0, 60.0), K=10)
    a = np.array([[10.0, 5.0], [50.0, 30.0], [3.0, 3.0]])
    b = np.array([[12.0, 4.0], [50.0, 30.0], [90.0, 55.0]])  # includes a standing agent and a long move
    dt = np.array([0.1, 0.1, 80.0])
    s = 0.5 * (GL_NODES + 1)
    ws = 0.5 * GL_WEIGHTS
    path = a[:, None, :] + s[None, :, None] * (b - a)[:, None, :]  # (N, n, 2)
    expected = np.einsum("n,mnij->mij", ws, basis.values(path)) * dt[:, None, None]
    np.testing.assert_allclose(basis.segment_integrals(a, b, dt), expected, rtol=1e-9, atol=1e-14)


@pytest.mark.parametrize("lengths, K", [((0.0, 1.0), 10), ((1.0, -2.0), 10), ((1.0, 1.0), 0), ((1.0, 1.0), 2.5)])
def test_basis_rejects_bad_parameters(lengths: tuple[float, float], K: int) -> None:
    with pytest.raises(ValueError, match="basis"):
        Basis(lengths, K=K)


def test_single_precision_segments_stay_close_to_exact() -> None:
    basis = Basis((100.0, 60.0), K=10)
    rng = np.random.default_rng(5)
    a = rng.uniform(0, 60, (500, 2))
    b = a + rng.normal(scale=0.2, size=(500, 2))
    exact = basis.segment_integrals(a, b, 0.1)
    fast = basis.segment_integrals(a, b, 0.1, np.float32)
    assert fast.dtype == np.float64
    assert np.max(np.abs(fast - exact)) <= 5e-6 * np.max(np.abs(exact))  # phases up to ~30 rad in float32


def test_short_moves_by_quadrature_match_the_closed_form() -> None:
    """A batch of short moves (a control tick's) is integrated by quadrature; long ones by the closed form."""
    from rover_agent.control import basis as basis_module

    basis = Basis((200.0, 150.0), K=10)
    rng = np.random.default_rng(8)
    a = rng.uniform(0, 150, (400, 2))
    b = a + rng.normal(scale=0.1, size=(400, 2))
    b[:5] = a[:5]  # standing agents
    dt = rng.uniform(0.05, 0.2, 400)
    quadrature = basis.segment_integrals(a, b, dt)
    try:
        basis_module._GAUSS_PHASE = -1.0  # every batch takes the closed form
        closed = basis.segment_integrals(a, b, dt)
    finally:
        basis_module._GAUSS_PHASE = 0.1
    np.testing.assert_allclose(quadrature, closed, rtol=0, atol=1e-13 * np.max(np.abs(closed)))


@pytest.mark.parametrize("n", [1, 300])  # a rover's few points (direct) and a simulator's many (recurrence)
@pytest.mark.parametrize("dtype, tol", [(np.float64, 1e-12), (np.float32, 1e-5)])
def test_rollout_terms_are_the_cosines_and_sines_of_every_mode(n: int, dtype: type, tol: float) -> None:
    basis = Basis((100.0, 60.0), K=10)
    points = np.random.default_rng(2).uniform(0, 60, (n, 7, 2))
    cos, sin = basis.rollout_terms(points, dtype)
    assert sin is not None and cos.shape == sin.shape == (10, n, 2, 7) and cos.dtype == dtype
    phase = points[:, :, :, None] * basis.omega  # (N, M, axis, K)
    np.testing.assert_allclose(cos, np.cos(phase).transpose(3, 0, 2, 1), rtol=0, atol=tol)
    np.testing.assert_allclose(sin, np.sin(phase).transpose(3, 0, 2, 1), rtol=0, atol=tol)
    np.testing.assert_allclose(basis.visit_sums(cos), basis.values(points).sum(axis=1), rtol=0, atol=50 * tol)
    # gradient_sums takes the weights with 1/h_k folded in; weighted_gradient folds it in itself
    w = np.random.default_rng(3).normal(size=(n, 10, 10))
    expected = basis.weighted_gradient(points, w[:, None])  # (N, M, 2)
    got = basis.gradient_sums(cos, sin, w * basis.inv_h)
    assert got.shape == expected.shape and got.dtype == np.float64
    np.testing.assert_allclose(got, expected, rtol=0, atol=100 * tol * np.max(np.abs(expected)))


@pytest.mark.parametrize("with_sin", [True, False])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_the_recurrence_on_flat_rows_is_the_recurrence_bit_for_bit(with_sin: bool, dtype: type) -> None:
    """``rollout_terms`` runs the three-term recurrence on each mode's slab as one flat row; the
    same recurrence written on the table's own axes (the factor 2 cos t broadcast over the
    cos|sin axis) gives the same tables to the bit."""
    basis = Basis((100.0, 60.0), K=16)
    points = np.random.default_rng(4).uniform(-5, 105, (15, 15, 2))  # a rover's teammates over its horizon
    cos, sin = basis.rollout_terms(points, dtype, with_sin=with_sin)
    theta = (points.transpose(0, 2, 1) * basis.omega[:, 1:2]).astype(dtype)  # (N, 2, M)
    table = np.empty((16, 2 if with_sin else 1, *theta.shape), dtype)
    table[0, 0], table[1, 0] = 1.0, np.cos(theta)
    if with_sin:
        table[0, 1], table[1, 1] = 0.0, np.sin(theta)
    two = table[1, 0] + table[1, 0]
    for k in range(2, 16):
        table[k] = two * table[k - 1]
        table[k] -= table[k - 2]
    np.testing.assert_array_equal(cos, table[:, 0])
    if with_sin:
        np.testing.assert_array_equal(sin, table[:, 1])
    else:
        assert sin is None


@pytest.mark.parametrize("M", [2, 3, 4, 5, 7])
def test_a_lattice_of_m_by_m_points_hides_from_every_mode_below_2m(M: int) -> None:
    """Why a team's K grows with it: M x M agents at the cell centres of a 150 m x 90 m field
    leave every coefficient with both indices below 2M at the value of the uniform target (0
    but for k = 0), so a K = 2M basis cannot tell that lattice from even coverage; mode 2M can."""
    L = (150.0, 90.0)
    east, north = ((np.arange(M) + 0.5) * side / M for side in L)
    lattice = np.stack(np.meshgrid(east, north, indexing="ij"), axis=-1).reshape(-1, 2)
    ck = Basis(L, K=2 * M + 1).values(lattice).mean(axis=0)  # (K, K)
    uniform = np.zeros_like(ck)
    uniform[0, 0] = ck[0, 0]
    assert np.allclose(ck[: 2 * M, : 2 * M], uniform[: 2 * M, : 2 * M], atol=1e-12)
    assert abs(ck[2 * M, 0]) > 1e-3 and abs(ck[0, 2 * M]) > 1e-3


def test_modes_for_team_sees_every_lattice_the_team_can_form() -> None:
    assert [modes_for_team(n) for n in (1, 5, 24, 25, 35, 36, 48, 49)] == [4, 6, 10, 12, 12, 14, 14, 16]
    assert modes_for_team(5, least=10) == 10
    assert modes_for_team(1000) == 16 and modes_for_team(1000, most=64) == 64  # 16: what a STATE carries
    assert all(modes_for_team(n) <= ROVER_K for n in range(1, 64))  # the rovers' basis serves 63
    for n in range(1, 200):
        # n agents make at most M = floor(sqrt(n)) points a side; the first mode to see them is
        # 2M, and the basis reaches one beyond it (K - 1 = 2M + 1).
        assert modes_for_team(n, most=64) - 1 == 2 * math.isqrt(n) + 1
    with pytest.raises(ValueError, match="at least one agent"):
        modes_for_team(0)
    with pytest.raises(ValueError, match="least"):
        modes_for_team(5, least=12, most=10)
    assert modes_for_team(1000, most=None) == 2 * math.isqrt(1000) + 2  # the need, uncapped


def test_largest_team_is_the_most_agents_a_basis_serves() -> None:
    assert [largest_team(K) for K in (10, 12, 16)] == [24, 35, 63]
    for K in range(4, 40):
        n = largest_team(K)
        assert modes_for_team(n, most=None) <= K < modes_for_team(n + 1, most=None)
    assert largest_team(3) == 0  # even one agent needs 4 (``modes_for_team(1)``)
