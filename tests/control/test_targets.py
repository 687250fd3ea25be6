"""Targets: grids -> phi_k by DCT, drawings, markers, role views, reconstruction, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from rover_agent.control import (
    Basis,
    Marker,
    compose,
    drawing_density,
    grid_coefficients,
    reconstruct,
    uniform_coefficients,
)
from rover_agent.control.targets import gaussian_coefficients, mass


def cell_integrals(edges: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """int of cos(omega s) over each [edges[i], edges[i+1]] in closed form -> (K, cells)."""
    lo, hi = np.minimum(edges[:-1], edges[1:]), np.maximum(edges[:-1], edges[1:])
    out = np.empty((len(omega), len(lo)))
    out[0] = hi - lo
    out[1:] = (np.sin(omega[1:, None] * hi) - np.sin(omega[1:, None] * lo)) / omega[1:, None]
    return out


def direct_quadrature(grid: np.ndarray, basis: Basis) -> np.ndarray:
    """phi_k cell by cell, no transform: the reference the DCT must equal."""
    H, W = grid.shape
    L1, L2 = basis.lengths
    ix = cell_integrals(np.linspace(0, L1, W + 1), basis.omega[0])
    iy = cell_integrals(np.linspace(L2, 0, H + 1), basis.omega[1])  # row 0 is north
    density = grid / (grid.sum() * (L1 / W) * (L2 / H))
    return np.einsum("rc,ic,jr->ij", density, ix, iy) * basis.inv_h


@pytest.mark.parametrize("shape, lengths", [((225, 450), (450.0, 225.0)), ((64, 64), (100.0, 100.0)), ((37, 91), (90.0, 50.0)), ((6, 4), (30.0, 40.0))])
def test_dct_equals_direct_quadrature(shape: tuple[int, int], lengths: tuple[float, float]) -> None:
    basis = Basis(lengths, K=10)
    grid = np.random.default_rng(1).random(shape)
    expected = direct_quadrature(grid, basis)
    got = grid_coefficients(grid, basis)
    assert np.max(np.abs(got - expected)) <= 1e-9 * np.max(np.abs(expected))
    assert mass(got, basis) == pytest.approx(1.0)


def test_row_zero_is_north() -> None:
    basis = Basis((100.0, 100.0), K=10)
    grid = np.zeros((10, 10))
    grid[0, 9] = 1.0  # north-east cell
    rec = reconstruct(grid_coefficients(grid, basis), basis, 10, 10)
    assert np.unravel_index(np.argmax(rec), rec.shape) == (0, 9)


def test_smooth_target_is_reconstructed_from_ten_modes() -> None:
    # Two smooth bumps on a non-square field; K = 10 keeps the max error within 4% of the
    # peak and the RMS error within 2% (measured: 2.8% and 1.0%).
    basis = Basis((120.0, 80.0), K=10)
    H, W = 160, 240
    X, Y = np.meshgrid((np.arange(W) + 0.5) * 120 / W, 80 - (np.arange(H) + 0.5) * 80 / H)
    g = np.exp(-((X - 50) ** 2 + (Y - 45) ** 2) / 800) + 0.3 * np.exp(-((X - 95) ** 2 + (Y - 20) ** 2) / 800)
    density = g / (g.sum() * (120 / W) * (80 / H))
    rec = reconstruct(grid_coefficients(g, basis), basis, W, H)
    assert np.max(np.abs(rec - density)) <= 0.04 * density.max()
    assert np.sqrt(np.mean((rec - density) ** 2)) <= 0.02 * np.sqrt(np.mean(density**2))


def test_uniform_grid_gives_the_uniform_coefficients() -> None:
    basis = Basis((70.0, 20.0), K=10)
    np.testing.assert_allclose(grid_coefficients(np.ones((20, 70)), basis), uniform_coefficients(basis), atol=1e-15)


# ----------------------------------------------------------------------------- drawings


def masks(shape: tuple[int, int] = (20, 30)) -> tuple[np.ndarray, np.ndarray]:
    attract = np.zeros(shape, dtype=bool)
    repel = np.zeros(shape, dtype=bool)
    attract[2:8, 3:10] = True
    repel[12:18, 20:28] = True
    return attract, repel


def test_attract_only_drawing_has_tiny_noise_elsewhere() -> None:
    a, _ = masks()
    d = drawing_density(a, None, seed=3)
    assert d.sum() == pytest.approx(1.0)
    peak = d[a]
    np.testing.assert_allclose(peak, peak[0])
    rest = d[~a] / peak[0]
    assert rest.min() >= 0.0 and rest.max() < 1e-3
    assert rest.std() > 0  # noise, not a constant
    np.testing.assert_array_equal(d, drawing_density(a, None, seed=3))  # same seed, same target


def test_repel_only_drawing_is_zero_there_and_noise_elsewhere() -> None:
    _, r = masks()
    d = drawing_density(None, r, seed=0)
    assert np.all(d[r] == 0.0)
    rest = d[~r]
    # U[0, a) noise, renormalised: positive, and its max about twice its mean.
    assert rest.min() >= 0.0 and rest.std() > 0
    assert rest.max() <= 2.2 * rest.mean()


def test_both_kinds_give_a_half_background() -> None:
    a, r = masks()
    d = drawing_density(a, r)
    top = d[a][0]
    np.testing.assert_allclose(d[a], top)
    assert np.all(d[r] == 0.0)
    np.testing.assert_allclose(d[~a & ~r], 0.5 * top)


def test_nothing_drawn_is_uniform_and_smoothing_keeps_mass() -> None:
    z = np.zeros((10, 12), dtype=bool)
    np.testing.assert_allclose(drawing_density(z, z), np.full((10, 12), 1 / 120))
    a, r = masks()
    smooth = drawing_density(a, r, smooth_cells=2.0)
    assert smooth.sum() == pytest.approx(1.0)
    assert smooth.max() < drawing_density(a, r).max()


# ----------------------------------------------------------------------------- markers


def test_gaussian_marker_coefficients_match_a_fine_grid() -> None:
    basis = Basis((120.0, 60.0), K=10)
    centre = (30.0, 50.0)  # near the north edge: the box truncates it
    H, W = 600, 1200
    X, Y = np.meshgrid((np.arange(W) + 0.5) * 120 / W, 60 - (np.arange(H) + 0.5) * 60 / H)
    sigma2 = 0.01 * 120.0**2
    g = np.exp(-((X - centre[0]) ** 2 + (Y - centre[1]) ** 2) / (2 * sigma2))
    fine = grid_coefficients(g, basis, max_shape=(H, W)) * g.sum() * (120 / W) * (60 / H)  # undo the normalisation
    np.testing.assert_allclose(gaussian_coefficients([centre], basis)[0], fine, rtol=0, atol=1e-5 * np.abs(fine).max())


def test_ee_attracts_and_dd_repels() -> None:
    basis = Basis((100.0, 100.0), K=10)
    ee = reconstruct(compose(basis, None, [Marker("ee", 27.5, 72.5)]), basis, 20, 20)
    assert np.unravel_index(np.argmax(ee), ee.shape) == (5, 5)
    dd = reconstruct(compose(basis, None, [Marker("dd", 50.0, 50.0)]), basis, 20, 20)
    assert dd[10, 10] < 0.2 * dd.max()


def test_a_lone_dd_is_the_papers_formula() -> None:
    """No drawing, one DD: phi = (1 - G) / eta, as in the paper's sum of Gaussians."""
    basis = Basis((120.0, 80.0), K=10)
    got = compose(basis, None, [Marker("dd", 40.0, 30.0)])
    g = gaussian_coefficients([[40.0, 30.0]], basis)[0]
    paper = uniform_coefficients(basis) * basis.area - g
    np.testing.assert_allclose(got, paper / mass(paper, basis), atol=1e-12)


def test_a_dd_empties_an_attract_stroke_it_falls_into() -> None:
    basis = Basis((100.0, 100.0), K=10)
    attract = np.zeros((20, 20), dtype=bool)
    attract[4:16, 4:16] = True  # a big central square
    drawing = grid_coefficients(drawing_density(attract, None), basis)
    with_dd = compose(basis, drawing, [Marker("dd", 50.0, 50.0)])
    before = reconstruct(drawing, basis, 20, 20)
    after = reconstruct(with_dd, basis, 20, 20)
    assert after[10, 10] < 0.1 * before[10, 10]
    assert after[5, 5] > 0.7 * before[5, 5]  # far corner of the stroke keeps its weight
    assert mass(with_dd, basis) == pytest.approx(1.0)


def test_ees_mix_in_by_mass_and_composition_is_normalised() -> None:
    basis = Basis((100.0, 50.0), K=10)
    a, _ = masks((25, 50))
    drawing = grid_coefficients(drawing_density(a, None), basis)
    ees = [Marker("ee", 80.0, 10.0, 2.0), Marker("ee", 60.0, 40.0, 1.0)]
    both = compose(basis, drawing, ees, marker_share=0.3)
    g = gaussian_coefficients([[80.0, 10.0], [60.0, 40.0]], basis)
    mixture = (2 * g[0] + g[1]) / 3
    np.testing.assert_allclose(both, 0.7 * drawing + 0.3 * mixture / mass(mixture, basis), atol=1e-12)
    assert mass(compose(basis, drawing, ees + [Marker("dd", 20.0, 40.0)]), basis) == pytest.approx(1.0)
    np.testing.assert_allclose(compose(basis), uniform_coefficients(basis))
    np.testing.assert_allclose(compose(basis, drawing), drawing)


# ----------------------------------------------------------------------------- bad input

BASIS = Basis((100.0, 100.0), K=10)


@pytest.mark.parametrize(
    "grid, needle",
    [
        (np.array([[1.0, np.nan], [1.0, 1.0]]), "NaN"),
        (np.array([[1.0, np.inf], [1.0, 1.0]]), "infinite"),
        (np.array([[1.0, -0.5], [1.0, 1.0]]), "negative"),
        (np.ones(5), "2-D"),
        (np.ones((2, 2, 2)), "2-D"),
        (np.array([["a", "b"]]), "dtype"),
        (np.array([[None, 1]], dtype=object), "dtype"),
        (np.zeros((0, 4)), "empty"),
        (np.zeros((3, 3)), "all zero"),
        (np.ones((1025, 2)), "cap"),
    ],
)
def test_bad_grids_raise_value_error_naming_the_problem(grid: np.ndarray, needle: str) -> None:
    with pytest.raises(ValueError, match=needle):
        grid_coefficients(grid, BASIS)


def test_grid_cap_is_configurable() -> None:
    with pytest.raises(ValueError, match="cap 8x8"):
        grid_coefficients(np.ones((9, 9)), BASIS, max_shape=(8, 8))
    grid_coefficients(np.ones((9, 9)), BASIS, max_shape=(16, 16))


def test_bad_drawings_raise_value_error() -> None:
    with pytest.raises(ValueError, match="differ in shape"):
        drawing_density(np.zeros((4, 4)), np.zeros((4, 5)))
    with pytest.raises(ValueError, match="only 0 and 1"):
        drawing_density(np.full((4, 4), 0.5), None)
    with pytest.raises(ValueError, match="attract or a repel"):
        drawing_density(None, None)
    with pytest.raises(ValueError, match="whole field"):
        drawing_density(None, np.ones((4, 4)))
    with pytest.raises(ValueError, match="NaN"):
        drawing_density(np.array([[0.0, np.nan]]), None)
    with pytest.raises(ValueError, match="cap"):
        drawing_density(np.zeros((2000, 3)), None)


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        (dict(kind="xx", x=1.0, y=1.0), "kind"),
        (dict(kind="ee", x=float("nan"), y=1.0), "finite"),
        (dict(kind="dd", x=1.0, y=1.0, weight=0.0), "weight"),
    ],
)
def test_bad_markers_raise_value_error(kwargs: dict, needle: str) -> None:
    with pytest.raises(ValueError, match=needle):
        Marker(**kwargs)


def test_reconstruction_rejects_wrong_shapes() -> None:
    with pytest.raises(ValueError, match="shape"):
        reconstruct(np.zeros((3, 3)), BASIS, 10, 10)
    with pytest.raises(ValueError, match="size"):
        reconstruct(np.zeros((10, 10)), BASIS, 0, 10)
