"""Curvilinear frames (ust_bench.geometry): exact round trips, extrapolation, kinks, torch/numpy agreement."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ust_bench.geometry import (
    crop_polyline,
    cumulative_length,
    dedupe_polyline,
    from_frenet,
    interpolate_polyline,
    polyline_length,
    resample_polyline,
    to_frenet,
)

ARC = np.stack([20.0 * np.cos(np.linspace(0, np.pi, 40)), 20.0 * np.sin(np.linspace(0, np.pi, 40))], axis=-1)
# 90-degree left, 80-degree left, ~100-degree right: kinks both ways, some sharp.
KINKED = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [8.0, 21.0], [20.0, 24.0]])
RNG_SEED = 0


def _in_tube(centerline: np.ndarray, n: int, width: float, rng: np.random.Generator) -> np.ndarray:
    """Random (s, d) over the whole length plus 10 m of extrapolation at each end, |d| < width."""
    length = polyline_length(centerline)
    return np.stack([rng.uniform(-10.0, length + 10.0, n), rng.uniform(-width, width, n)], axis=-1)


@pytest.mark.parametrize("centerline", [ARC, KINKED], ids=["curved", "kinked"])
def test_round_trip_xy_sd_xy_is_exact(centerline: np.ndarray) -> None:
    rng = np.random.default_rng(RNG_SEED)
    xy = rng.uniform(-25.0, 35.0, (5000, 2))
    back = from_frenet(to_frenet(xy, centerline), centerline)
    assert np.abs(back - xy).max() < 1e-5


@pytest.mark.parametrize("centerline", [ARC, KINKED], ids=["curved", "kinked"])
def test_round_trip_sd_xy_sd_is_exact_in_the_tube(centerline: np.ndarray) -> None:
    # Width 1.5 m: well inside the tube (the kinks' segments are >= 3 m long, the arc's radius is 20 m).
    rng = np.random.default_rng(RNG_SEED)
    sd = _in_tube(centerline, 5000, 1.5, rng)
    back = to_frenet(from_frenet(sd, centerline), centerline)
    assert np.abs(back - sd).max() < 1e-5


def test_on_the_centerline_s_is_arc_length_and_d_is_zero() -> None:
    for centerline in (ARC, KINKED):
        s = np.linspace(0.0, polyline_length(centerline), 101)
        pts = interpolate_polyline(centerline, s)
        sd = to_frenet(pts, centerline)
        np.testing.assert_allclose(sd[:, 0], s, atol=1e-9)
        np.testing.assert_allclose(sd[:, 1], 0.0, atol=1e-9)


def test_straight_line_matches_plain_coordinates() -> None:
    # Independent reference: along a straight line through (1, 2) at 30 degrees, (s, d) is a rotation.
    a = np.deg2rad(30.0)
    t, n = np.array([np.cos(a), np.sin(a)]), np.array([-np.sin(a), np.cos(a)])
    line = np.array([1.0, 2.0]) + np.array([0.0, 4.0, 9.0])[:, None] * t
    rng = np.random.default_rng(1)
    xy = rng.uniform(-20, 20, (300, 2))
    sd = to_frenet(xy, line)
    np.testing.assert_allclose(sd[:, 0], (xy - line[0]) @ t, atol=1e-9)
    np.testing.assert_allclose(sd[:, 1], (xy - line[0]) @ n, atol=1e-9)  # + to the left


def test_points_beyond_the_ends_extrapolate_linearly() -> None:
    # Before the start: along the first segment (+x), after the end: along the last one.
    sd = np.array([[-5.0, 0.0], [-5.0, 2.0], [polyline_length(KINKED) + 7.0, -1.0]])
    xy = from_frenet(sd, KINKED)
    np.testing.assert_allclose(xy[0], [-5.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(xy[1], [-5.0, 2.0], atol=1e-12)
    last = KINKED[-1] - KINKED[-2]
    t = last / np.linalg.norm(last)
    n = np.array([-t[1], t[0]])
    np.testing.assert_allclose(xy[2], KINKED[-1] + 7.0 * t - 1.0 * n, atol=1e-12)
    np.testing.assert_allclose(to_frenet(xy, KINKED), sd, atol=1e-9)


def test_kink_outside_wedge_and_inside_pick_the_nearest_segment_line() -> None:
    # Right angle at (10, 0): first segment along +x, second along +y; the outside wedge is x > 10, y < 0.
    cl = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    # On the outside bisector (direction (1, -1)): arc length of the vertex, |d| = distance to both lines.
    sd = to_frenet(np.array([[12.0, -2.0]]), cl)
    np.testing.assert_allclose(sd, [[10.0, -2.0]], atol=1e-12)
    # Either side of the bisector: the segment whose line is nearer is used, d is the distance to that line.
    sd = to_frenet(np.array([[11.0, -3.0], [13.0, -1.0]]), cl)
    np.testing.assert_allclose(sd[:, 1], [-3.0, -3.0], atol=1e-12)  # -y for the first, -(x-10) for the second
    assert sd[0, 0] < 10.0 < sd[1, 0]  # the wedge is split between the two segments, continuously
    # Inside the corner (x < 10, y > 0): nearer line again, and s is continuous across the bisector.
    inside = np.array([[9.0, 0.5], [9.5, 1.0], [9.0 - 1e-9, 1.0], [9.0 + 1e-9, 1.0]])
    sd = to_frenet(inside, cl)
    np.testing.assert_allclose(sd[:2, 1], [0.5, 0.5], atol=1e-12)
    assert abs(sd[2, 0] - sd[3, 0]) < 1e-6
    # A wedge point is reached by from_frenet (a plain orthogonal projection could not invert it).
    np.testing.assert_allclose(from_frenet(to_frenet(np.array([[11.0, -3.0]]), cl), cl), [[11.0, -3.0]], atol=1e-12)


def test_torch_matches_numpy_batched_and_is_differentiable() -> None:
    rng = np.random.default_rng(2)
    cls = np.stack([resample_polyline(ARC, 30), resample_polyline(KINKED, 30)])  # [B, S, 2]
    xy = rng.uniform(-20, 25, (2, 50, 2))  # [B, N, 2]
    sd_np = np.stack([to_frenet(xy[b], cls[b]) for b in range(2)])
    sd_t = to_frenet(torch.tensor(xy), torch.tensor(cls))
    assert isinstance(sd_t, torch.Tensor) and sd_t.shape == (2, 50, 2)
    np.testing.assert_allclose(sd_t.numpy(), sd_np, atol=1e-12)
    # float32 decoder path: differentiable in (s, d), and broadcasting one centerline over K modes.
    sd = torch.tensor(_in_tube(ARC, 40, 1.0, rng), dtype=torch.float32).reshape(4, 10, 2).requires_grad_()
    xy_t = from_frenet(sd, torch.tensor(resample_polyline(ARC, 30), dtype=torch.float32))  # [K, N, 2]
    assert xy_t.dtype == torch.float32 and xy_t.shape == (4, 10, 2)
    xy_t.sum().backward()
    assert sd.grad is not None and torch.isfinite(sd.grad).all() and sd.grad.abs().sum() > 0


def test_polyline_helpers() -> None:
    sq = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]])
    assert polyline_length(sq) == pytest.approx(7.0)
    np.testing.assert_allclose(cumulative_length(sq), [0.0, 3.0, 7.0])
    assert torch.allclose(polyline_length(torch.tensor(sq)), torch.tensor(7.0, dtype=torch.float64))
    r = resample_polyline(sq, 8)
    assert r.shape == (8, 2)
    np.testing.assert_allclose(np.hypot(*np.diff(r, axis=0).T), 1.0, atol=1e-12)  # equal spacing in arc length
    np.testing.assert_allclose(r[[0, -1]], sq[[0, -1]])
    dup = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 1e-9], [2.0, 0.0]])
    np.testing.assert_allclose(dedupe_polyline(dup), [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    c = crop_polyline(sq, 1.0, 5.0)
    np.testing.assert_allclose(c, [[1.0, 0.0], [3.0, 0.0], [3.0, 2.0]])
    assert polyline_length(crop_polyline(sq, -5.0, 50.0)) == pytest.approx(7.0)  # clamped to the polyline


def test_degenerate_centerlines_are_rejected() -> None:
    with pytest.raises(ValueError, match="zero-length"):
        to_frenet(np.zeros((1, 2)), np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]]))
    with pytest.raises(ValueError, match="S>=2"):
        from_frenet(np.zeros((1, 2)), np.array([[0.0, 0.0]]))
