"""Curvilinear (Frenet) frames along polyline lane centerlines (paper section IV-A, Argoverse: "2-d curvilinear
coordinate system").

The centerline multimodal decoder predicts in a 2-D frame ``(s, d)`` attached to a lane centerline: ``s`` is the
arc length along the centerline (m) and ``d`` the signed lateral offset (m, positive to the left of the direction
of travel), as in the Argoverse baseline's ``get_nt_distance`` (argoverse-api ``centerline_utils.py``). A plain
nearest-point projection is not invertible on the outside of a kink (a whole wedge of points projects onto the
vertex), so this module uses a well-defined piecewise map instead, the *miter* map:

- Vertex ``i`` of the polyline carries a miter vector ``m_i = (n_{i-1} + n_i) / (1 + n_{i-1} . n_i)``, where ``n_j``
  is the unit left normal of segment ``j``; the first and last vertices carry their segment's normal. Since
  ``m_i . n_{i-1} = m_i . n_i = 1``, the offset curve at distance ``d`` is made of straight lines parallel to the
  segments, and the miter line through vertex ``i`` bisects the angle between its two segments.
- ``from_frenet``: with segment ``i`` such that ``s_i <= s < s_{i+1}`` and ``u = (s - s_i) / len_i``,
  ``xy = P_i + u (P_{i+1} - P_i) + d ((1 - w) m_i + w m_{i+1})`` with ``w = clip(u, 0, 1)``. On the centerline
  (``d = 0``) ``s`` is exactly the arc length; away from it, ``d`` is exactly the perpendicular distance to the
  segment's line.
- ``to_frenet`` inverts this in closed form: ``d = (xy - P_i) . n_i`` and ``u`` is the solution of a linear
  equation. The segment chosen is the one whose miter quadrilateral contains the point (the bisectors make this
  the segment whose *line* is nearest: consistent on both sides of every kink, and the wedge on the outside of a
  kink is split between its two segments along the bisector); among several such quadrilaterals (far from a
  tight curve, or where the polyline comes back near itself) the smallest ``|d|`` wins.
- Beyond the ends, both maps extrapolate linearly along the first/last segment (``s < 0`` or ``s > length``).

The round trip ``from_frenet(to_frenet(xy)) == xy`` is exact (to floating-point precision) for every point inside
the tube where the quadrilaterals are non-degenerate: on the inside of a bend that is ``|d|`` below the distance
at which neighbouring miter lines cross (roughly the bend's radius of curvature). A point outside every valid
quadrilateral (deep on the inside of a hairpin) falls back to the nearest segment with clipped ``u``; that case
is not invertible and is documented here rather than hidden.

All functions accept numpy arrays or torch tensors and return the same kind. The torch path is differentiable
with respect to ``xy``/``sd`` (the decoder maps predicted ``(s, d)`` back to world coordinates), and every
function broadcasts over leading batch dimensions of both points and centerlines.
"""

from __future__ import annotations

from typing import Final, TypeVar

import numpy as np
import torch

Array = TypeVar("Array", np.ndarray, torch.Tensor)

#: Segments shorter than this (m) are degenerate: their direction is undefined. Use ``dedupe_polyline`` first.
MIN_SEGMENT: Final[float] = 1e-9
#: Floor on ``1 + n_{i-1} . n_i`` (the miter denominator); only a full 180-degree reversal reaches it.
_MITER_EPS: Final[float] = 1e-9
#: Slack on the ``0 <= u <= 1`` test so that points on a miter line are claimed by either neighbour.
_U_TOL: Final[float] = 1e-12


def _to_torch(x: np.ndarray | torch.Tensor) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x
    return torch.as_tensor(np.asarray(x, dtype=np.float64))


def _like(out: torch.Tensor, ref: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
    return out if isinstance(ref, torch.Tensor) else out.detach().cpu().numpy()


def _frame(
    cl: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-segment geometry of centerlines ``cl`` [..., S, 2].

    Returns:
        seg: [..., S-1, 2] segment vectors; seg_len: [..., S-1]; tan, nrm: [..., S-1, 2] unit tangent and left
        normal; miter: [..., S, 2] miter vectors at the vertices; s_cum: [..., S] arc length at the vertices.
    """
    if cl.shape[-1] != 2 or cl.dim() < 2 or cl.shape[-2] < 2:
        raise ValueError(f"centerline must have shape [..., S>=2, 2], got {tuple(cl.shape)}")
    seg = cl[..., 1:, :] - cl[..., :-1, :]  # [..., S-1, 2]
    seg_len = torch.linalg.vector_norm(seg, dim=-1)  # [..., S-1]
    if bool((seg_len < MIN_SEGMENT).any()):
        raise ValueError("centerline has repeated consecutive points (zero-length segment); use dedupe_polyline")
    tan = seg / seg_len[..., None]  # [..., S-1, 2]
    nrm = torch.stack([-tan[..., 1], tan[..., 0]], dim=-1)  # [..., S-1, 2] left normal
    n_prev, n_next = nrm[..., :-1, :], nrm[..., 1:, :]  # [..., S-2, 2]
    denom = (1.0 + (n_prev * n_next).sum(-1)).clamp_min(_MITER_EPS)  # [..., S-2]
    inner = (n_prev + n_next) / denom[..., None]  # [..., S-2, 2]
    miter = torch.cat([nrm[..., :1, :], inner, nrm[..., -1:, :]], dim=-2)  # [..., S, 2]
    s_cum = torch.cat([torch.zeros_like(seg_len[..., :1]), torch.cumsum(seg_len, dim=-1)], dim=-1)  # [..., S]
    return seg, seg_len, tan, nrm, miter, s_cum


def to_frenet(xy: Array, centerline: Array) -> Array:
    """World points to curvilinear ``(s, d)`` along a centerline (the miter map of the module docstring).

    Args:
        xy: [..., N, 2] points, m.
        centerline: [..., S, 2] polyline, m, S >= 2, no repeated consecutive points; leading dimensions broadcast
            against those of ``xy``.

    Returns:
        [..., N, 2] ``(s, d)``: arc length along the centerline from its first vertex (m; < 0 before the start,
        > length after the end) and signed lateral offset (m, + to the left). Same array kind as ``xy``.
    """
    p = _to_torch(xy)
    cl = _to_torch(centerline).to(p.dtype)
    seg, seg_len, tan, nrm, miter, s_cum = _frame(cl)
    n_seg = seg.shape[-2]
    rel = p[..., :, None, :] - cl[..., None, :-1, :]  # [..., N, S-1, 2]
    d = (rel * nrm[..., None, :, :]).sum(-1)  # [..., N, S-1] exact perpendicular offset to each segment's line
    m_a, m_b = miter[..., None, :-1, :], miter[..., None, 1:, :]  # [..., 1, S-1, 2]
    along = (rel * tan[..., None, :, :]).sum(-1)  # [..., N, S-1]
    num = along - d * (m_a * tan[..., None, :, :]).sum(-1)  # [..., N, S-1]
    den = seg_len[..., None, :] + d * ((m_b - m_a) * tan[..., None, :, :]).sum(-1)  # [..., N, S-1]
    ok_den = den > MIN_SEGMENT
    u = num / torch.where(ok_den, den, torch.ones_like(den))  # [..., N, S-1]
    # End segments extrapolate with a constant normal: there u = along / len exactly (same half-planes as above).
    u_lin = along / seg_len[..., None, :]  # [..., N, S-1]
    idx = torch.arange(n_seg, device=p.device)
    first = (idx == 0) & (u_lin < 0)
    last = (idx == n_seg - 1) & (u_lin > 1)
    u = torch.where(first | last, u_lin, u)
    valid = (ok_den & (u >= -_U_TOL) & (u <= 1 + _U_TOL)) | first | last  # [..., N, S-1]

    # Fallback for points in no valid quadrilateral: nearest segment (clipped projection); not invertible.
    u_clip = u_lin.clamp(0.0, 1.0)
    foot = rel - u_clip[..., None] * seg[..., None, :, :]  # [..., N, S-1, 2]
    dist = torch.linalg.vector_norm(foot, dim=-1)  # [..., N, S-1]
    inf = torch.full_like(d, torch.inf)
    pick_valid = torch.argmin(torch.where(valid, d.abs(), inf), dim=-1, keepdim=True)  # [..., N, 1]
    pick_near = torch.argmin(dist, dim=-1, keepdim=True)  # [..., N, 1]
    any_valid = valid.any(dim=-1, keepdim=True)  # [..., N, 1]
    pick = torch.where(any_valid, pick_valid, pick_near)  # [..., N, 1]
    u_sel = torch.where(any_valid, u, u_clip).gather(-1, pick)[..., 0]  # [..., N]
    d_sel = d.gather(-1, pick)[..., 0]  # [..., N]
    s0 = s_cum[..., None, :-1].expand(d.shape).gather(-1, pick)[..., 0]  # [..., N]
    ln = seg_len[..., None, :].expand(d.shape).gather(-1, pick)[..., 0]  # [..., N]
    sd = torch.stack([s0 + u_sel * ln, d_sel], dim=-1)  # [..., N, 2]
    return _like(sd, xy)  # type: ignore[return-value]


def from_frenet(sd: Array, centerline: Array) -> Array:
    """Curvilinear ``(s, d)`` back to world points (the miter map of the module docstring).

    Args:
        sd: [..., N, 2] arc length (m) and signed left offset (m).
        centerline: [..., S, 2] polyline, m; leading dimensions broadcast against those of ``sd``.

    Returns:
        [..., N, 2] world points, m. Same array kind as ``sd``; differentiable in ``sd`` on the torch path.
    """
    q = _to_torch(sd)
    cl = _to_torch(centerline).to(q.dtype)
    batch = torch.broadcast_shapes(q.shape[:-2], cl.shape[:-2])
    cl = cl.expand(*batch, *cl.shape[-2:])  # [..., S, 2]
    q = q.expand(*batch, *q.shape[-2:])  # [..., N, 2]
    seg, seg_len, tan, nrm, miter, s_cum = _frame(cl)
    s, d = q[..., 0], q[..., 1]  # [..., N]
    n_seg = seg.shape[-2]
    if n_seg == 1:
        i = torch.zeros(s.shape, dtype=torch.long, device=q.device)
    else:  # segment i with s_i <= s < s_{i+1}; the first and last segments also take s beyond the ends
        i = torch.searchsorted(s_cum[..., 1:-1].contiguous(), s.detach().contiguous(), right=True)  # [..., N]

    def take(a: torch.Tensor) -> torch.Tensor:  # [..., M] -> [..., N] at index i
        return a.gather(-1, i)

    def take2(a: torch.Tensor) -> torch.Tensor:  # [..., M, 2] -> [..., N, 2] at index i
        return a.gather(-2, i[..., None].expand(*i.shape, 2))

    u = (s - take(s_cum)) / take(seg_len)  # [..., N]
    w = u.clamp(0.0, 1.0)[..., None]  # [..., N, 1]
    m = (1.0 - w) * take2(miter[..., :-1, :]) + w * take2(miter[..., 1:, :])  # [..., N, 2]
    xy = take2(cl[..., :-1, :]) + u[..., None] * take2(seg) + d[..., None] * m  # [..., N, 2]
    return _like(xy, sd)  # type: ignore[return-value]


def segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of points to segments ``a -> b`` (m), broadcast over the leading axes of all three.

    Args:
        p, a, b: [..., 2] points and segment end points; a zero-length segment is its end point.

    Returns:
        [...] the point-to-segment distance.
    """
    ab = b - a  # [..., 2]
    len2 = (ab**2).sum(-1)  # [...]
    u = np.clip(((p - a) * ab).sum(-1) / np.where(len2 > 0, len2, 1.0), 0.0, 1.0)  # [...]
    d = a + u[..., None] * ab - p  # [..., 2]
    return np.hypot(d[..., 0], d[..., 1])


def cumulative_length(polyline: Array) -> Array:
    """Arc length at each vertex.

    Args:
        polyline: [..., S, 2] points, m.

    Returns:
        [..., S] arc length from the first vertex, m (0 at the first).
    """
    if isinstance(polyline, torch.Tensor):
        seg = torch.linalg.vector_norm(polyline[..., 1:, :] - polyline[..., :-1, :], dim=-1)  # [..., S-1]
        return torch.cat([torch.zeros_like(seg[..., :1]), torch.cumsum(seg, dim=-1)], dim=-1)
    pl = np.asarray(polyline, dtype=np.float64)
    seg = np.hypot(*np.moveaxis(np.diff(pl, axis=-2), -1, 0))  # [..., S-1]
    return np.concatenate([np.zeros_like(seg[..., :1]), np.cumsum(seg, axis=-1)], axis=-1)


def polyline_length(polyline: Array) -> Array | float:
    """Total length of a polyline.

    Args:
        polyline: [..., S, 2] points, m.

    Returns:
        [...] length, m (a float for a single numpy polyline).
    """
    out = cumulative_length(polyline)[..., -1]
    return float(out) if isinstance(out, np.ndarray) and out.ndim == 0 else out


def dedupe_polyline(polyline: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """Drop vertices closer than ``tol`` to the previous kept vertex (e.g. the shared end points of lanes).

    Args:
        polyline: [S, 2] points, m.
        tol: m.

    Returns:
        [S', 2] float64 polyline with no segment shorter than ``tol`` (the last vertex is always kept).
    """
    pl = np.asarray(polyline, dtype=np.float64)
    if len(pl) < 2:
        return pl.copy()
    keep = np.ones(len(pl), dtype=bool)
    seg = np.hypot(*np.diff(pl, axis=0).T)  # [S-1]
    keep[1:] = seg >= tol
    if not keep[1:].all():  # a run of tiny steps can add up: walk only when some were dropped
        last = pl[0]
        for j in range(1, len(pl)):
            keep[j] = float(np.hypot(*(pl[j] - last))) >= tol
            if keep[j]:
                last = pl[j]
        if not keep[-1] and keep.sum() > 1:  # keep the true end point instead of its near-duplicate
            keep[np.flatnonzero(keep)[-1]] = False
            keep[-1] = True
        elif not keep[-1]:
            keep[-1] = True
    return pl[keep]


def interpolate_polyline(polyline: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points at given arc lengths along a polyline, extrapolating linearly beyond its ends.

    Args:
        polyline: [S, 2] points, m, S >= 2, no repeated consecutive points.
        s: [M] arc lengths, m.

    Returns:
        [M, 2] points, m (the centerline points of ``from_frenet`` at ``d = 0``).
    """
    pl = np.asarray(polyline, dtype=np.float64)
    s = np.asarray(s, dtype=np.float64)
    cum = cumulative_length(pl)  # [S]
    i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(pl) - 2)  # [M]
    u = (s - cum[i]) / (cum[i + 1] - cum[i])  # [M]
    return pl[i] + u[:, None] * (pl[i + 1] - pl[i])


def resample_polyline(polyline: np.ndarray, num: int) -> np.ndarray:
    """Resample a polyline to ``num`` points equally spaced in arc length (end points kept).

    Args:
        polyline: [S, 2] points, m, S >= 2, with positive length.
        num: number of output points, >= 2.

    Returns:
        [num, 2] float64 points, m.
    """
    if num < 2:
        raise ValueError(f"num must be >= 2, got {num}")
    pl = dedupe_polyline(polyline)
    if len(pl) < 2:
        raise ValueError("polyline has zero length")
    length = cumulative_length(pl)[-1]
    return interpolate_polyline(pl, np.linspace(0.0, length, num))


def crop_polyline(polyline: np.ndarray, s_start: float, s_end: float) -> np.ndarray:
    """The part of a polyline between two arc lengths, with interpolated end points (clamped to the polyline).

    Args:
        polyline: [S, 2] points, m, no repeated consecutive points.
        s_start: m, start arc length.
        s_end: m, end arc length (> s_start).

    Returns:
        [S', 2] float64 polyline, S' >= 2.
    """
    pl = np.asarray(polyline, dtype=np.float64)
    cum = cumulative_length(pl)
    a, b = max(float(s_start), 0.0), min(float(s_end), float(cum[-1]))
    if b <= a:
        raise ValueError(f"empty crop [{s_start}, {s_end}] of a polyline of length {cum[-1]}")
    inner = pl[(cum > a) & (cum < b)]
    ends = interpolate_polyline(pl, np.array([a, b]))
    return dedupe_polyline(np.concatenate([ends[:1], inner, ends[1:]], axis=0))
