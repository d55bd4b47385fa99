"""Voxel / RoI-grid point -> camera geometry and image-feature sampling (one home for both).

Used by SFFA (voxel centres) and by the RoI head's image sampling when SFFA is off (RoI grid
points). Points live in the *augmented* ego frame of their sample; each sample's
`CameraBatch.T_aug_from_ego` records the augmentation (global rotation, flip, scaling,
translation), so a point is first mapped back with `inv(T_aug_from_ego)` (a general 4x4
inverse: scaling and flips make it non-rigid) and then projected with the sensor's own
`T_cam_from_ego`, intrinsics and OpenCV distortion by `geometry.camera.project_points`
(reused as is, one call per sample, vectorised over points and cameras). Geometry is done
in float64; results come back in the points' dtype.

Pixel and feature conventions. Pixel centres sit at integer coordinates (OpenCV): pixel
column `i` covers u in [i - 0.5, i + 0.5). A feature map of stride `s` has its cell `j`
centred at input pixel `s * j + (s - 1) / 2` (cell j covers input pixels s*j .. s*j+s-1),
the convention every backbone in `model/image` keeps exactly (stride-2 ops are
kernel-4/pad-1 or kernel-2 convolutions, 2x2 merges and average pools; upsampling uses
the exact scale factor). In `F.grid_sample(align_corners=False)` terms the normalised
coordinate of input pixel u on a map of width w is `2 (u + 0.5) / (s w) - 1`.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from aydiv_cli.contracts.cameras import CameraBatch
from aydiv_cli.geometry.camera import project_points
from aydiv_cli.geometry.transforms import apply

__all__ = [
    "mean_over_cameras",
    "neighbourhood_offsets",
    "project_to_cameras",
    "sample_image_features",
]


def project_to_cameras(
    xyz_aug: torch.Tensor,
    batch_index: torch.Tensor,
    cameras: CameraBatch,
    min_depth: float = 0.1,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Project points (P, 3) of the augmented ego frames into every camera of their sample.

    batch_index (P,) gives each point's sample. Returns `uv (P, C, 2)` in input pixels,
    `depth (P, C)` camera-frame z in metres and `visible (P, C)` bool: in front of the camera
    (z > min_depth), inside the real image (`cameras.image_size`, i.e. u in [-0.5, w - 0.5)),
    inside the distortion model's monotonic radius, and the camera is `valid`. `uv` and
    `depth` are finite everywhere but meaningful only where visible. No gradient flows
    through the geometry (it is detached): it decides *where* to look, not *what* is seen.
    """
    P = xyz_aug.shape[0]
    B, C = cameras.valid.shape
    out_dtype = xyz_aug.dtype if xyz_aug.dtype.is_floating_point else torch.float32
    dev = xyz_aug.device
    uv = torch.zeros(P, C, 2, dtype=out_dtype, device=dev)
    depth = torch.zeros(P, C, dtype=out_dtype, device=dev)
    visible = torch.zeros(P, C, dtype=torch.bool, device=dev)
    if P == 0:
        return uv, depth, visible
    pts = xyz_aug.detach()[:, :3].to(torch.float64)
    bidx = batch_index.to(device=dev, dtype=torch.long)
    T_ego_from_aug = torch.linalg.inv(cameras.T_aug_from_ego.to(device=dev, dtype=torch.float64))
    K = cameras.K.to(device=dev, dtype=torch.float64)
    dist = cameras.dist.to(device=dev, dtype=torch.float64)
    T = cameras.T_cam_from_ego.to(device=dev, dtype=torch.float64)
    size = cameras.image_size.to(device=dev, dtype=torch.float64)
    cam_valid = cameras.valid.to(dev)
    for b in range(B):  # one call per sample; vectorised over its points and cameras
        sel = (bidx == b).nonzero(as_tuple=True)[0]
        if sel.numel() == 0:
            continue
        ego = apply(T_ego_from_aug[b], pts[sel])
        uv_b, z_b, ok_b = project_points(
            ego, K[b], dist[b], T[b], size[b, :, 0], size[b, :, 1], min_depth=min_depth
        )  # (C, Nb, 2), (C, Nb), (C, Nb)
        uv[sel] = uv_b.transpose(0, 1).to(out_dtype)
        depth[sel] = z_b.transpose(0, 1).to(out_dtype)
        visible[sel] = ok_b.transpose(0, 1) & cam_valid[b][None, :]
    return uv, depth, visible


def neighbourhood_offsets(
    size: int, stride: int, spacing: float = 1.0, device=None, dtype=torch.float32
) -> torch.Tensor:
    """(size*size, 2) pixel offsets (du, dv) of a size x size grid, `spacing * stride` apart.

    Row-major over (dv, du), centre sample included (size odd puts it in the middle).
    """
    r = (torch.arange(size, device=device, dtype=dtype) - (size - 1) / 2) * (spacing * stride)
    dv, du = torch.meshgrid(r, r, indexing="ij")
    return torch.stack([du.reshape(-1), dv.reshape(-1)], dim=-1)


def _rank_in_group(group: torch.Tensor, num_groups: int) -> tuple[torch.Tensor, int]:
    """Position of each element among the elements of its group (stable), and the max count."""
    counts = torch.bincount(group, minlength=num_groups)
    order = torch.argsort(group, stable=True)
    starts = torch.cumsum(counts, 0) - counts
    rank = torch.empty_like(group)
    rank[order] = torch.arange(group.numel(), device=group.device) - starts[group[order]]
    return rank, int(counts.max().item()) if counts.numel() else 0


def sample_image_features(
    features: torch.Tensor,
    uv: torch.Tensor,
    visible: torch.Tensor,
    batch_index: torch.Tensor,
    stride: int,
    offsets: torch.Tensor | None = None,
) -> torch.Tensor:
    """Bilinear image features at projected points: (P, C, K, Ci), zero where not visible.

    features (B, C, Ci, h, w) at `stride` input pixels per cell; uv (P, C, 2) input pixels
    from `project_to_cameras`; visible (P, C); batch_index (P,); offsets (K, 2) pixel
    offsets added to uv (None: K = 1, the projection itself; see `neighbourhood_offsets`).
    One `F.grid_sample(align_corners=False, padding_mode="zeros")` call over all B*C maps:
    each sample's points are laid out on a grid padded to the largest per-sample count.
    Samples falling outside a feature map read zeros there; differentiable w.r.t. features.
    """
    B, C, Ci, h, w = features.shape
    P = uv.shape[0]
    if offsets is None:
        offsets = uv.new_zeros(1, 2)
    offsets = offsets.to(device=uv.device, dtype=uv.dtype)
    K = offsets.shape[0]
    if P == 0:
        return features.new_zeros(0, C, K, Ci)
    bidx = batch_index.to(device=uv.device, dtype=torch.long)
    pix = uv[:, :, None, :] + offsets[None, None]  # (P, C, K, 2)
    scale = uv.new_tensor([2.0 / (stride * w), 2.0 / (stride * h)])
    grid = (pix + 0.5) * scale - 1.0
    grid = torch.where(visible[:, :, None, None], grid, torch.full_like(grid, 2.0))
    rank, p_max = _rank_in_group(bidx, B)
    slot = bidx * p_max + rank  # each point's row in the (B * p_max) padded layout
    padded = grid.new_full((B * p_max, C, K, 2), 2.0)  # 2.0 lies outside: zeros
    padded[slot] = grid
    padded = padded.view(B, p_max, C, K, 2).transpose(1, 2).reshape(B * C, p_max, K, 2)
    dt = torch.promote_types(features.dtype, torch.float32)  # a reduced-precision grid is off
    sampled = F.grid_sample(  # by up to 1/256 of the map (autocast runs it in float32 anyway)
        features.reshape(B * C, Ci, h, w).to(dt),
        padded.to(dt),
        mode="bilinear",
        padding_mode="zeros",
        align_corners=False,
    )  # (B*C, Ci, p_max, K)
    sampled = sampled.view(B, C, Ci, p_max, K).permute(0, 3, 1, 4, 2)  # (B, p_max, C, K, Ci)
    out = sampled.reshape(B * p_max, C, K, Ci).index_select(0, slot)
    return out * visible[:, :, None, None].to(out.dtype)


def mean_over_cameras(samples: torch.Tensor, visible: torch.Tensor) -> torch.Tensor:
    """(P, C, K, Ci) per-camera samples -> (P, K, Ci): mean over the cameras that see a point.

    Zero for a point no camera sees (e.g. RoI-grid image features when SFFA is off).
    """
    w = visible.to(samples.dtype)
    total = (samples * w[:, :, None, None]).sum(1)
    return total / w.sum(1).clamp(min=1)[:, None, None]


def sample_image_at_points(
    xyz: torch.Tensor,
    batch: torch.Tensor,
    image_features: torch.Tensor,
    cameras: CameraBatch,
    stride: int,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Bilinear image features (P, Ci) at the projections of points (P, 3) (augmented ego frame
    of sample `batch` (P,)), averaged over the cameras that see each point; visible (P,).

    Geometry and sampling as SFFA's (the functions above).
    """
    uv, _, visible = project_to_cameras(xyz, batch, cameras)
    feats = sample_image_features(image_features, uv, visible, batch, stride)  # (P, C, 1, Ci)
    return mean_over_cameras(feats, visible)[:, 0], visible.any(1)
