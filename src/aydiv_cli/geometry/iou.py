"""Rotated BEV and 3D IoU of upright boxes `(x, y, z, length, width, height, yaw)`, in torch.

Conventions (docs/ARCHITECTURE.md; METRICS §1 "3D IoU" and §4):

- BEV intersection is the exact area of the intersection of the two rotated rectangles,
  computed by Sutherland-Hodgman clipping of box A against box B *in B's frame* (B becomes
  the axis-aligned rectangle `[-l/2, l/2] x [-w/2, w/2]`, so every clip line is axis-aligned
  and every new vertex lies exactly on it), then the shoelace formula about the polygon's
  first vertex. Relative rotations and offsets are formed per pair from per-box `cos`/`sin`,
  so a pair's value does not depend on which other pairs are computed with it and yaw may
  be any real number (no wrapping needed).
- Vertices within a tolerance of a clip line (`16 * eps * pair scale`) count as on it: no
  intersection vertex is made there. This keeps identical boxes, shared or collinear edges,
  touching boxes and nested boxes exact up to rounding; the area error is O(eps * size^2).
- `bev_iou = I / (S_a + S_b - I)`; `iou3d = I * h_overlap / (V_a + V_b - I * h_overlap)`
  with `h_overlap = max(0, min(top) - max(bottom))` (closed z intervals: touching gives 0).
  IoU is 0 when the union is not positive (zero-size boxes), never NaN, and clamped to
  [0, 1]. Sizes are clamped at 0. Waymo's extra rule "0 if any of l, w, h <= 0.01" belongs
  to the Waymo metric, not here: tiny boxes get their true IoU.
- The dtype of the inputs (promoted) is the compute dtype; float64 for evaluation. Works on
  any device; no host transfers besides the `nonzero` that selects candidate pairs.
- Pairwise versions skip pairs whose circumscribed circles (or z intervals, for 3D) do not
  overlap, and work in bounded blocks (`_BLOCK` cheap pair elements for the candidate test,
  `_KERNEL_CHUNK` pairs at a time for the clipping), so memory stays bounded for any N, M.
- Gradients are not a goal: autograd runs through (no in-place ops on inputs, guarded
  denominators, finite gradients) but the gradient is that of the piecewise formula and is
  untested. Use these as targets/metrics, not as losses.
"""

from __future__ import annotations

import math

import torch

__all__ = [
    "bev_intersection",
    "bev_intersection_aligned",
    "bev_iou",
    "bev_iou_aligned",
    "iou3d",
    "iou3d_aligned",
    "nearest_bev_iou",
]

# Candidate-test block (elements of N x M handled at once) and clipping chunk (pairs at once;
# the clipper keeps roughly 150 values per pair alive, so this is ~40M elements).
_BLOCK = 1 << 22
_KERNEL_CHUNK = 1 << 18

# Feature columns produced by `_features`.
_X, _Y, _Z, _HL, _HW, _HH, _C, _S = range(8)


def _prepare(a: torch.Tensor, b: torch.Tensor | None = None):
    """Validate (N, >=7) boxes and bring them to one floating dtype and a's device."""
    a = torch.as_tensor(a)
    tensors = [a] if b is None else [a, torch.as_tensor(b, device=a.device)]
    dtype = tensors[0].dtype
    for t in tensors[1:]:
        dtype = torch.promote_types(dtype, t.dtype)
    if not dtype.is_floating_point:
        dtype = torch.get_default_dtype()
    out = []
    for t in tensors:
        if t.dim() != 2 or t.shape[1] < 7:
            raise ValueError(f"boxes must have shape (N, 7), got {tuple(t.shape)}")
        out.append(t[:, :7].to(dtype))
    return out


def _features(boxes: torch.Tensor) -> torch.Tensor:
    """(N, 8): x, y, z, l/2, w/2, h/2 (clamped >= 0), cos(yaw), sin(yaw)."""
    half = boxes[:, 3:6].clamp(min=0) / 2
    yaw = boxes[:, 6:7]
    return torch.cat([boxes[:, :3], half, torch.cos(yaw), torch.sin(yaw)], dim=1)


def _safe(x: torch.Tensor) -> torch.Tensor:
    """Denominator that is never 0 (keeps unused `where` branches and their grads finite)."""
    return torch.where(x == 0, torch.ones_like(x), x)


def _compact(q: torch.Tensor, o: torch.Tensor, valid: torch.Tensor, cap: int):
    """Move the valid entries of each row to its front (order kept); at most `cap` per row."""
    pos = valid.cumsum(1) - 1
    tgt = torch.where(valid & (pos < cap), pos, torch.full_like(pos, cap))
    zeros = q.new_zeros(q.shape[0], cap + 1)
    q = zeros.scatter(1, tgt, q)[:, :cap]
    o = zeros.scatter(1, tgt, o)[:, :cap]
    return q, o, valid.sum(1).clamp(max=cap)


def _clip(q, o, count, bound, sign: float, tol):
    """Clip polygons (vertices (q, o), `count` live) to `sign * q <= bound` (Sutherland-Hodgman).

    `q` is the coordinate the clip line is perpendicular to, `o` the other one. New vertices
    get `q = sign * bound` exactly. Output capacity is input capacity + 1, the exact bound
    for a convex polygon.
    """
    n = q.shape[1]
    idx = torch.arange(n, device=q.device)
    live = idx < count[:, None]
    nxt = torch.where(idx + 1 < count[:, None], idx + 1, torch.zeros_like(idx))
    d = bound[:, None] - sign * q
    dn = d.gather(1, nxt)
    on = o.gather(1, nxt)
    keep = live & (d >= -tol)
    cross = live & (((d > tol) & (dn < -tol)) | ((d < -tol) & (dn > tol)))
    t = d / _safe(d - dn)
    o_new = o + t * (on - o)
    q_new = (sign * bound)[:, None].expand(-1, n)
    cq = torch.stack([q, q_new], dim=2).reshape(-1, 2 * n)
    co = torch.stack([o, o_new], dim=2).reshape(-1, 2 * n)
    cv = torch.stack([keep, cross], dim=2).reshape(-1, 2 * n)
    return _compact(cq, co, cv, n + 1)


def _bev_inter_feats(fa: torch.Tensor, fb: torch.Tensor) -> torch.Tensor:
    """Intersection areas (P,) of paired boxes given as `_features` rows (P, 8)."""
    eps = torch.finfo(fa.dtype).eps
    cb, sb = fb[:, _C], fb[:, _S]
    dx = fa[:, _X] - fb[:, _X]
    dy = fa[:, _Y] - fb[:, _Y]
    # A's centre and rotation in B's frame.
    cx = dx * cb + dy * sb
    cy = dy * cb - dx * sb
    c = fa[:, _C] * cb + fa[:, _S] * sb
    s = fa[:, _S] * cb - fa[:, _C] * sb
    ax, ay, bx, by = fa[:, _HL], fa[:, _HW], fb[:, _HL], fb[:, _HW]
    tol = 16 * eps * (cx.abs() + cy.abs() + ax + ay + bx + by)
    tol = tol[:, None]
    # A's corners, CCW: (+l, +w), (-l, +w), (-l, -w), (+l, -w).
    sl = fa.new_tensor([1.0, -1.0, -1.0, 1.0])
    sw = fa.new_tensor([1.0, 1.0, -1.0, -1.0])
    px = cx[:, None] + sl * (c * ax)[:, None] - sw * (s * ay)[:, None]
    py = cy[:, None] + sl * (s * ax)[:, None] + sw * (c * ay)[:, None]
    count = torch.full_like(cx, 4, dtype=torch.long)
    px, py, count = _clip(px, py, count, bx, 1.0, tol)
    px, py, count = _clip(px, py, count, bx, -1.0, tol)
    py, px, count = _clip(py, px, count, by, 1.0, tol)
    py, px, count = _clip(py, px, count, by, -1.0, tol)
    # Shoelace about the first vertex.
    n = px.shape[1]
    idx = torch.arange(n, device=px.device)
    live = idx < count[:, None]
    nxt = torch.where(idx + 1 < count[:, None], idx + 1, torch.zeros_like(idx))
    qx = px - px[:, :1]
    qy = py - py[:, :1]
    cr = qx * qy.gather(1, nxt) - qx.gather(1, nxt) * qy
    area = 0.5 * torch.where(live, cr, torch.zeros_like(cr)).sum(1).abs()
    sa, sb_ = 4 * ax * ay, 4 * bx * by
    area = torch.minimum(area, torch.minimum(sa, sb_))
    return torch.where((sa > 0) & (sb_ > 0), area, torch.zeros_like(area))


def _ratio(inter: torch.Tensor, va: torch.Tensor, vb: torch.Tensor) -> torch.Tensor:
    """inter / (va + vb - inter), 0 where that union is not positive, clamped to [0, 1]."""
    union = va + vb - inter
    ok = union > 0
    iou = inter / torch.where(ok, union, torch.ones_like(union))
    return torch.where(ok, iou, torch.zeros_like(iou)).clamp(0, 1)


def _zoverlap(fa: torch.Tensor, fb: torch.Tensor) -> torch.Tensor:
    dz = fb[:, _Z] - fa[:, _Z]
    ha, hb = fa[:, _HH], fb[:, _HH]
    top = torch.minimum(ha, dz + hb)
    bottom = torch.maximum(-ha, dz - hb)
    return (top - bottom).clamp(min=0)


def _aligned_feats(fa: torch.Tensor, fb: torch.Tensor, kind: str) -> torch.Tensor:
    """kind: 'inter' (BEV intersection), 'bev' (BEV IoU), '3d' (3D IoU) for paired features."""
    if kind == "3d":
        h = _zoverlap(fa, fb)
        # Skip the clipping where the z intervals are disjoint (cheap and common).
        inter = torch.zeros_like(h)
        sel = (h > 0).nonzero(as_tuple=True)[0]
        if sel.numel():
            inter.index_put_((sel,), _bev_inter_feats(fa[sel], fb[sel]) * h[sel])
        va = 8 * fa[:, _HL] * fa[:, _HW] * fa[:, _HH]
        vb = 8 * fb[:, _HL] * fb[:, _HW] * fb[:, _HH]
        return _ratio(inter, va, vb)
    inter = _bev_inter_feats(fa, fb)
    if kind == "inter":
        return inter
    return _ratio(inter, 4 * fa[:, _HL] * fa[:, _HW], 4 * fb[:, _HL] * fb[:, _HW])


def _aligned(a, b, kind: str) -> torch.Tensor:
    a, b = _prepare(a, b)
    if a.shape[0] != b.shape[0]:
        raise ValueError(f"aligned boxes need equal counts, got {a.shape[0]} and {b.shape[0]}")
    fa, fb = _features(a), _features(b)
    parts = [
        _aligned_feats(fa[i : i + _KERNEL_CHUNK], fb[i : i + _KERNEL_CHUNK], kind)
        for i in range(0, fa.shape[0], _KERNEL_CHUNK)
    ]
    return torch.cat(parts) if parts else a.new_zeros(0)


def _aabb_half(f: torch.Tensor) -> torch.Tensor:
    """(N, 2) half extents (x, y) of the axis-aligned rectangle around each rotated box."""
    c, s = f[:, _C].abs(), f[:, _S].abs()
    return torch.stack([c * f[:, _HL] + s * f[:, _HW], s * f[:, _HL] + c * f[:, _HW]], 1)


def _bev_iou_bound(ga, gb, ha, hb) -> torch.Tensor:
    """(n, m) upper bound of the BEV IoU: the intersection is at most that of the boxes'
    axis-aligned rectangles (half extents ha, hb) and at most the smaller area, and
    I / (S_a + S_b - I) grows with I."""
    lo = torch.maximum(ga[:, None, _X : _Y + 1] - ha[:, None], gb[None, :, _X : _Y + 1] - hb[None])
    hi = torch.minimum(ga[:, None, _X : _Y + 1] + ha[:, None], gb[None, :, _X : _Y + 1] + hb[None])
    ext = (hi - lo).clamp(min=0)
    sa = 4 * ga[:, _HL] * ga[:, _HW]
    sb = 4 * gb[:, _HL] * gb[:, _HW]
    inter = torch.minimum(ext[..., 0] * ext[..., 1], torch.minimum(sa[:, None], sb[None]))
    return _ratio(inter, sa[:, None], sb[None])


def _pairwise_feats(fa, fb, kind: str, la=None, lb=None, above=None) -> torch.Tensor:
    """(N, M) values for all pairs of feature rows; zero where boxes cannot overlap.

    `la`, `lb` (optional int labels): pairs with different labels are left at 0.
    `above` (kind 'bev' only): pairs whose BEV IoU cannot exceed this value (the bound of
    `_bev_iou_bound`, with a margin of 1e-6 against rounding) are left at 0 too, so
    `result > above` is exact while the clipping runs only on the pairs that may pass.
    """
    n, m = fa.shape[0], fb.shape[0]
    out = fa.new_zeros(n, m)
    if n == 0 or m == 0:
        return out
    ra = torch.hypot(fa[:, _HL], fa[:, _HW])
    rb = torch.hypot(fb[:, _HL], fb[:, _HW])
    pos_a = (fa[:, _HL] > 0) & (fa[:, _HW] > 0)
    pos_b = (fb[:, _HL] > 0) & (fb[:, _HW] > 0)
    if above is not None:
        ha, hb = _aabb_half(fa), _aabb_half(fb)
    cols = min(m, _BLOCK)
    rows = max(1, _BLOCK // cols)
    for r0 in range(0, n, rows):
        r1 = min(n, r0 + rows)
        for c0 in range(0, m, cols):
            c1 = min(m, c0 + cols)
            ga, gb = fa[r0:r1], fb[c0:c1]
            dx = ga[:, None, _X] - gb[None, :, _X]
            dy = ga[:, None, _Y] - gb[None, :, _Y]
            reach = (ra[r0:r1, None] + rb[None, c0:c1]) * 1.001
            cand = (dx * dx + dy * dy <= reach * reach) & pos_a[r0:r1, None] & pos_b[None, c0:c1]
            if kind == "3d":
                dz = (ga[:, None, _Z] - gb[None, :, _Z]).abs()
                cand &= dz < ga[:, None, _HH] + gb[None, :, _HH]
            if la is not None:
                cand &= la[r0:r1, None] == lb[None, c0:c1]
            if above is not None:
                cand &= _bev_iou_bound(ga, gb, ha[r0:r1], hb[c0:c1]) > above - 1e-6
            ii, jj = cand.nonzero(as_tuple=True)
            for k in range(0, ii.numel(), _KERNEL_CHUNK):
                i = ii[k : k + _KERNEL_CHUNK]
                j = jj[k : k + _KERNEL_CHUNK]
                vals = _aligned_feats(ga[i], gb[j], kind)
                out.index_put_((i + r0, j + c0), vals)
    return out


def _pairwise(a, b, kind: str) -> torch.Tensor:
    a, b = _prepare(a, b)
    return _pairwise_feats(_features(a), _features(b), kind)


def bev_intersection(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Pairwise (N, M) BEV intersection areas of rotated boxes a (N, 7) and b (M, 7)."""
    return _pairwise(a, b, "inter")


def bev_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Pairwise (N, M) rotated BEV IoU of boxes a (N, 7) and b (M, 7)."""
    return _pairwise(a, b, "bev")


def iou3d(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Pairwise (N, M) 3D IoU: BEV intersection x z overlap over V_a + V_b - I."""
    return _pairwise(a, b, "3d")


def bev_intersection_aligned(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """BEV intersection areas (N,) of paired boxes a[i], b[i]."""
    return _aligned(a, b, "inter")


def bev_iou_aligned(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Rotated BEV IoU (N,) of paired boxes a[i], b[i]."""
    return _aligned(a, b, "bev")


def iou3d_aligned(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """3D IoU (N,) of paired boxes a[i], b[i]."""
    return _aligned(a, b, "3d")


def _nearest_bev_rects(boxes: torch.Tensor) -> torch.Tensor:
    """Axis-aligned (x1, y1, x2, y2) after snapping yaw to the nearest multiple of pi/2.

    As OpenPCDet's `boxes3d_lidar_to_aligned_bev_boxes`: with `r = |yaw - pi*floor(yaw/pi +
    1/2)|` in [0, pi/2], keep (l, w) when r < pi/4, else swap them.
    """
    yaw = boxes[:, 6]
    rot = (yaw - torch.floor(yaw / math.pi + 0.5) * math.pi).abs()
    lw = boxes[:, 3:5].clamp(min=0)
    dims = torch.where((rot < math.pi / 4)[:, None], lw, lw.flip(1))
    return torch.cat([boxes[:, :2] - dims / 2, boxes[:, :2] + dims / 2], dim=1)


def nearest_bev_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Pairwise (N, M) axis-aligned BEV IoU after snapping yaws to multiples of pi/2.

    OpenPCDet's anchor-assignment IoU (`boxes3d_nearest_bev_iou`), except that a
    non-positive union gives 0 instead of dividing by max(union, 1e-6).
    """
    a, b = _prepare(a, b)
    ra, rb = _nearest_bev_rects(a), _nearest_bev_rects(b)
    n, m = ra.shape[0], rb.shape[0]
    out = ra.new_zeros(n, m)
    if n == 0 or m == 0:
        return out
    area_a = (ra[:, 2] - ra[:, 0]) * (ra[:, 3] - ra[:, 1])
    area_b = (rb[:, 2] - rb[:, 0]) * (rb[:, 3] - rb[:, 1])
    rows = max(1, _BLOCK // m)
    parts = []
    for r0 in range(0, n, rows):
        g = ra[r0 : r0 + rows, None]
        iw = (torch.minimum(g[..., 2], rb[:, 2]) - torch.maximum(g[..., 0], rb[:, 0])).clamp(min=0)
        ih = (torch.minimum(g[..., 3], rb[:, 3]) - torch.maximum(g[..., 1], rb[:, 1])).clamp(min=0)
        inter = iw * ih
        parts.append(_ratio(inter, area_a[r0 : r0 + rows, None], area_b[None]))
    return torch.cat(parts)
