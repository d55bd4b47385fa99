"""Pinhole cameras with OpenCV radial-tangential distortion, batched over cameras, in torch.

Conventions (ARCHITECTURE.md): OpenCV camera frame (z forward, x right, y down); `K` 3x3 (fx, fy,
cx, cy and skew `K[0, 1]` used; the last row is assumed `0 0 1`); `dist = (k1, k2, p1, p2,
k3)` in OpenCV order (shorter vectors are zero-padded, None means none); `T_cam_from_ego`
4x4. Pixel coordinates follow OpenCV: pixel (i, j) has its centre at u = i, v = j. Results
are computed in the dtype of the points (float64 for sub-micropixel agreement with OpenCV).
"""

from __future__ import annotations

import math

import torch

from aydiv_cli.geometry.transforms import apply, invert

__all__ = ["distort", "monotonic_radius2", "pixel_rays", "project_points", "unproject_depth"]


def _dist5(dist, like: torch.Tensor) -> torch.Tensor:
    """Distortion coefficients as (..., 5) in `like`'s dtype/device (zero-padded)."""
    if dist is None:
        return like.new_zeros(5)
    d = torch.as_tensor(dist).to(like)
    if d.shape[-1] < 5:
        d = torch.nn.functional.pad(d, (0, 5 - d.shape[-1]))
    return d[..., :5]


def distort(xn: torch.Tensor, yn: torch.Tensor, dist: torch.Tensor):
    """OpenCV forward distortion of normalised coordinates (..., N) with dist (..., 5).

    `r2 = x^2 + y^2`, `f = 1 + k1 r2 + k2 r2^2 + k3 r2^3`,
    `xd = x f + 2 p1 x y + p2 (r2 + 2 x^2)`, `yd = y f + p1 (r2 + 2 y^2) + 2 p2 x y`.
    Returns (xd, yd).
    """
    d = _dist5(dist, xn)
    k1, k2, p1, p2, k3 = (d[..., i : i + 1] for i in range(5))
    x2, y2, xy = xn * xn, yn * yn, xn * yn
    r2 = x2 + y2
    f = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = xn * f + 2 * p1 * xy + p2 * (r2 + 2 * x2)
    yd = yn * f + p1 * (r2 + 2 * y2) + 2 * p2 * xy
    return xd, yd


def monotonic_radius2(dist: torch.Tensor, r_max: float = 100.0) -> torch.Tensor:
    """Per camera (...,) the squared normalised radius where the radial model stops being monotonic.

    The radial map `r -> r (1 + k1 r^2 + k2 r^4 + k3 r^6)` has derivative
    `g(u) = 1 + 3 k1 u + 5 k2 u^2 + 7 k3 u^3` with `u = r^2`; the result is the first root of
    `g` in (0, r_max^2] (bracketed on a log grid, then bisected in float64), or `inf` if `g`
    stays positive. Tangential terms are ignored (they are small for real lenses).
    """
    dev = dist.device if isinstance(dist, torch.Tensor) else None
    d = _dist5(dist, torch.zeros((), dtype=torch.float64, device=dev))
    k1, k2, k3 = (d[..., i : i + 1] for i in (0, 1, 4))
    if bool((d[..., [0, 1, 4]] >= 0).all()):  # g > 0 for all u >= 0: no fold (incl. no lens)
        return torch.full(d.shape[:-1], float("inf"), dtype=d.dtype, device=d.device)

    def g(u):
        return 1 + u * (3 * k1 + u * (5 * k2 + u * 7 * k3))

    grid = torch.logspace(-6, 2 * math.log10(r_max), 512, dtype=d.dtype, device=d.device)
    grid = grid.expand(*d.shape[:-1], -1)
    bad = g(grid) <= 0
    has = bad.any(-1)
    first = bad.to(torch.int8).argmax(-1, keepdim=True)
    hi = grid.gather(-1, first)
    lo = torch.where(first > 0, grid.gather(-1, (first - 1).clamp(min=0)), torch.zeros_like(hi))
    for _ in range(40):
        mid = (lo + hi) / 2
        pos = g(mid) > 0
        lo = torch.where(pos, mid, lo)
        hi = torch.where(pos, hi, mid)
    return torch.where(has, lo[..., 0], torch.full_like(lo[..., 0], float("inf")))


def project_points(
    points_ego: torch.Tensor,
    K: torch.Tensor,
    dist: torch.Tensor | None,
    T_cam_from_ego: torch.Tensor,
    width,
    height,
    min_depth: float = 0.1,
):
    """Project ego points (N, 3) into C cameras.

    K (C, 3, 3), dist (C, 5) or None, T_cam_from_ego (C, 4, 4), width/height (C,) or scalars.
    Returns `uv (C, N, 2)`, `depth (C, N)` (camera-frame z) and `valid (C, N)`: depth >
    min_depth, inside the image and normalised radius^2 below
    `monotonic_radius2(dist)` (beyond it the distortion folds far points back into the image).
    A single camera (K (3, 3), dist (5,), T (4, 4)) gives (N, 2), (N,), (N,). `uv` is only
    meaningful where valid (it stays finite elsewhere).

    Pixel convention (OpenCV): pixel centres sit at integer coordinates, so pixel (row i,
    column j) covers u in [j - 0.5, j + 0.5) and the image spans [-0.5, W - 0.5); use
    `pixel_index(uv)` to get the pixel a point falls in.
    """
    pts = torch.as_tensor(points_ego)
    if not pts.dtype.is_floating_point:
        pts = pts.to(torch.get_default_dtype())
    K = torch.as_tensor(K, device=pts.device).to(pts.dtype)
    single = K.dim() == 2
    T = torch.as_tensor(T_cam_from_ego, device=pts.device).to(pts.dtype)
    if single:
        K, T = K[None], T[None]
        dist = None if dist is None else torch.as_tensor(dist)[None]
    c = K.shape[0]
    d = _dist5(dist, pts).expand(c, 5)
    w = torch.as_tensor(width, device=pts.device).to(pts.dtype).expand(c)
    h = torch.as_tensor(height, device=pts.device).to(pts.dtype).expand(c)

    cam = apply(T, pts[..., :3].expand(c, -1, -1))  # (C, N, 3)
    z = cam[..., 2]
    front = z > min_depth
    zs = torch.where(front, z, torch.ones_like(z))
    xn, yn = cam[..., 0] / zs, cam[..., 1] / zs
    xd, yd = distort(xn, yn, d)
    u = K[:, 0, 0, None] * xd + K[:, 0, 1, None] * yd + K[:, 0, 2, None]
    v = K[:, 1, 1, None] * yd + K[:, 1, 2, None]
    r2_max = monotonic_radius2(d).to(pts.dtype)
    valid = (
        front
        & (xn * xn + yn * yn < r2_max[:, None])
        & (u >= -0.5)
        & (u < w[:, None] - 0.5)
        & (v >= -0.5)
        & (v < h[:, None] - 0.5)
    )
    uv = torch.stack([u, v], dim=-1)
    if single:
        return uv[0], z[0], valid[0]
    return uv, z, valid


def pixel_index(uv: torch.Tensor) -> torch.Tensor:
    """Integer (column, row) of the pixel each projected point falls in (OpenCV centres)."""
    return torch.floor(uv + 0.5).long()


def pixel_rays(K: torch.Tensor, width: int, height: int, dtype=None) -> torch.Tensor:
    """Rays (H, W, 3) = K^-1 (u, v, 1) for pixel centres (u = column, v = row), z = 1.

    Undistorted pinhole model: `depth * ray` is the camera-frame point of a pixel whose
    z-depth is `depth`. Computed in `dtype` (default: K's floating dtype, else float32).
    """
    K = torch.as_tensor(K)
    dtype = dtype or (K.dtype if K.dtype.is_floating_point else torch.float32)
    K = K.to(dtype)
    u = torch.arange(int(width), dtype=dtype, device=K.device)
    v = torch.arange(int(height), dtype=dtype, device=K.device)
    fx, fy, cx, cy, skew = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    y = ((v - cy) / fy)[:, None].expand(-1, int(width))
    x = (u[None, :] - cx - skew * y) / fx
    return torch.stack([x, y, torch.ones_like(x)], dim=-1)


def unproject_depth(depth: torch.Tensor, K: torch.Tensor, T_cam_from_ego: torch.Tensor):
    """Ego-frame points (P, 3) of the pixels of a z-depth map (H, W) with depth > 0.

    Points come in row-major pixel order, i.e. the order of `(depth > 0).nonzero()`.
    Assumes an undistorted camera (undistort the image first, or accept the lens error).
    Computed in the depth map's floating dtype (float32 for integer maps).
    """
    depth = torch.as_tensor(depth)
    if not depth.dtype.is_floating_point:
        depth = depth.to(torch.float32)
    rays = pixel_rays(torch.as_tensor(K, device=depth.device), depth.shape[1], depth.shape[0])
    rays = rays.to(depth.dtype)
    mask = depth > 0
    cam = rays[mask] * depth[mask][:, None]
    T = torch.as_tensor(T_cam_from_ego, device=depth.device)
    return apply(invert(T if T.dtype.is_floating_point else T.to(depth.dtype)), cam)
