"""Residual box coding (OpenPCDet `ResidualCoder`) and direction bins.

For an anchor (xa, ya, za, la, wa, ha, ra) with diagonal d = sqrt(la^2 + wa^2):

    xt = (xg - xa) / d    yt = (yg - ya) / d    zt = (zg - za) / ha
    lt = log(lg / la)     wt = log(wg / wa)     ht = log(hg / ha)    rt = rg - ra

Boxes use the geometric centre (ARCHITECTURE.md), so z needs no bottom/centre shift. The yaw
residual is regressed through `sin_difference` (sin(a - b) = sin a cos b - cos a sin b on the
yaw channel, OpenPCDet's `add_sin_difference`), which is blind to a flip by pi; the direction
classifier (`num_bins` bins of yaw - dir_offset, OpenPCDet `get_direction_target`) restores it.
"""

from __future__ import annotations

import math

import torch


def limit_period(val: torch.Tensor, offset: float = 0.5, period: float = math.pi) -> torch.Tensor:
    """val - floor(val / period + offset) * period, in [-offset, 1 - offset) * period."""
    return val - torch.floor(val / period + offset) * period


def wrap_angle(a: torch.Tensor) -> torch.Tensor:
    """Wrap to [-pi, pi)."""
    return limit_period(a, 0.5, 2 * math.pi)


def encode(boxes: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """Residuals (..., 7) of boxes w.r.t. anchors (broadcasting); sizes must be positive."""
    xa, ya, za, la, wa, ha, ra = anchors.unbind(-1)
    xg, yg, zg, lg, wg, hg, rg = boxes.unbind(-1)
    la, wa, ha = (v.clamp(min=1e-5) for v in (la, wa, ha))
    lg, wg, hg = (v.clamp(min=1e-5) for v in (lg, wg, hg))
    d = torch.sqrt(la * la + wa * wa)
    return torch.stack(
        [
            (xg - xa) / d,
            (yg - ya) / d,
            (zg - za) / ha,
            torch.log(lg / la),
            torch.log(wg / wa),
            torch.log(hg / ha),
            rg - ra,
        ],
        dim=-1,
    )


def decode(deltas: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """Boxes (..., 7) from residuals and anchors (inverse of `encode`; yaw not wrapped)."""
    xa, ya, za, la, wa, ha, ra = anchors.unbind(-1)
    xt, yt, zt, lt, wt, ht, rt = deltas.unbind(-1)
    d = torch.sqrt(la * la + wa * wa)
    return torch.stack(
        [
            xt * d + xa,
            yt * d + ya,
            zt * ha + za,
            torch.exp(lt) * la,
            torch.exp(wt) * wa,
            torch.exp(ht) * ha,
            rt + ra,
        ],
        dim=-1,
    )


def sin_difference(pred: torch.Tensor, target: torch.Tensor):
    """Replace the yaw channel by sin(p)cos(t) and cos(p)sin(t) (their difference is sin(p - t))."""
    a = torch.sin(pred[..., 6:7]) * torch.cos(target[..., 6:7])
    b = torch.cos(pred[..., 6:7]) * torch.sin(target[..., 6:7])
    return torch.cat([pred[..., :6], a], -1), torch.cat([target[..., :6], b], -1)


def direction_target(yaw: torch.Tensor, dir_offset: float, num_bins: int) -> torch.Tensor:
    """Direction bin (long) of each yaw: floor(((yaw - offset) mod 2pi) / (2pi / bins))."""
    period = 2 * math.pi / num_bins
    rot = limit_period(yaw - dir_offset, 0.0, 2 * math.pi)
    return torch.floor(rot / period).long().clamp(0, num_bins - 1)


def apply_direction(yaw: torch.Tensor, bins: torch.Tensor, dir_offset: float, num_bins: int):
    """Yaw in [-pi, pi) put into the predicted direction bin (OpenPCDet's decode step)."""
    period = 2 * math.pi / num_bins
    rot = limit_period(yaw - dir_offset, 0.0, period)
    return wrap_angle(rot + dir_offset + period * bins.to(yaw.dtype))
