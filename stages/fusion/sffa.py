"""`fusion: sffa` — AYDIV's sparse fused feature attention: image features aligned to the
non-empty voxels (voxel query, image keys / values; paper: one head).

For each voxel (centre in the augmented ego frame of its sample):

1. project the centre into every camera of its sample, undoing the augmentation
   (`model.projection.project_to_cameras`);
2. gather image features at a `neighbourhood x neighbourhood` grid of samples around the
   projection, `spacing * stride` input pixels apart (one feature cell at spacing 1), in
   every camera that sees the centre (`sample_image_features`): T = cameras * K keys;
3. one-head (configurable) attention with the voxel feature as the query and the gathered
   image features as keys / values, with `ReLU(q k^T / sqrt(d))` in place of the softmax:
   `F^SFFA = W_o RMSNorm(sum_j ReLU(q k_j / sqrt(d)) v_j)` (`similarity: relu_dot`), or
   with the ReLU on the query's and the keys' features, `ReLU(q) ReLU(k_j) / sqrt(d)`
   (`relu_features`, the ReLU linear attention of EfficientViT);
4. (`mlp`, default on) the MLP the paper shares with the block after GDA, in that block's
   pre-norm residual form: `F^SFFA + MLP(LN(F^SFFA))` (Linear, GELU, Linear; hidden width
   `mlp_ratio` x out_channels).

Readings where the paper is silent: the RMSNorm normalises the attended values (as the LN in
GDA's `LN(alpha v)`), which also supplies the scale a softmax would have given; the ReLU
weights are left un-normalised by default (`normalize: none`, the paper's formula; `sum`
divides by their sum + eps); keys carry a learned embedding of the sample's position in the
neighbourhood (so the attention knows where a sample lies relative to the projection);
samples of cameras that do not see the voxel, and neighbourhood samples that fall outside
the real image, are masked out (weight exactly 0); `W_o` has no bias, so a voxel that no
camera sees gets exactly zero features and `visible = False` (it is also skipped: only
visible voxels are computed, the MLP included). `zero_init` (off by default) starts `W_o` and
the MLP's last layer at zero, the zero-initialised residual branch of ControlNet / ReZero: at
step 0 F^SFFA is exactly zero and the detector is the LiDAR-only one, and W_o's gradient
(the attended features times the upstream gradient) brings the image path in. No gradient
flows through the projection geometry.

`detach_image` (off by default) stops SFFA's gradient at the image maps: SFFA's own layers
still learn, but the image backbone learns only from what reads the maps directly (the VGA
with `model.roi_head.camera_grid`). Why it exists: in 9 of 12 trained GCFAT + SFFA runs the
image map flattened to a constant (benchmarks/probe_fusion.py), while without SFFA, trained by
the VGA's reading alone, it stays alive; at step 0 SFFA's gradient at the map is ten times the
VGA's. With it the map stays alive (4 `synth` runs), yet the model scored no better at equal
wall time (benchmarks/results/synth-fusion-r9.jsonl), so it is off by default.

Why `relu_features` exists: the K keys of one voxel are neighbouring samples of one image
patch, so their `q.k_j` tend to share a sign, and a voxel whose every `q.k_j <= 0` attends
to nothing (the attended vector is exactly zero: no image information, and no gradient to
q, k or the image through the ReLU). At initialisation that is 87 % or 10 % of the visible
voxels of synth-tiny frames (model seeds 0, 1); training silences them: 86 % and 100 %
after the two seeds of the synth-tiny ablation's full model (1280 steps), so its fusion is
all but off. `ReLU(q).ReLU(k_j)` is zero only where the two have no positive channel in
common (none of those voxels at initialisation). It is not the default: on `synth` (two
seeds, 90 minutes) it scored as `relu_dot` did and one of its runs still ended with a flat
image map (benchmarks/results/synth-fusion-r7.jsonl).

"Shares" is read as the same layer form as GCFAT's post-GDA MLP, not tied weights: tying
would force SFFA's channels to equal an image stage's, and that MLP works on image tokens
while this one works on voxel-aligned features.
"""

from __future__ import annotations

from typing import ClassVar, Literal

import torch
from pydantic import Field
from torch import nn

from aydiv_cli.contracts.cameras import CameraBatch
from aydiv_cli.contracts.fusion import Fusion, FusionStage
from aydiv_cli.model.image.common import Mlp
from aydiv_cli.model.projection import (
    neighbourhood_offsets,
    project_to_cameras,
    sample_image_features,
)
from aydiv_cli.registry import StageConfig


class SFFAConfig(StageConfig):
    """SFFA sizes (paper: one head); voxel and image channels come from the parts it joins."""

    out_channels: int = Field(64, ge=1, description="channels of F^SFFA per voxel")
    dim: int = Field(64, ge=1, description="attention (query / key / value) channels")
    heads: int = Field(1, ge=1, description="attention heads (paper: 1)")
    neighbourhood: int = Field(3, ge=1, description="n: n x n image samples per camera")
    spacing: float = Field(1.0, gt=0, description="sample spacing in feature cells")
    similarity: Literal["relu_dot", "relu_features"] = Field(
        "relu_dot",
        description="attention weight of a key: ReLU(q.k / sqrt(d)) (relu_dot) or "
        "ReLU(q).ReLU(k) / sqrt(d) (relu_features, ReLU linear attention)",
    )
    normalize: Literal["none", "sum"] = Field(
        "none", description="ReLU weights as they are (paper) or divided by their sum"
    )
    voxel_level: int = Field(
        4, ge=1, description="sparse-CNN level whose non-empty voxels SFFA fuses (1..4)"
    )
    eps: float = Field(1e-6, gt=0, description="RMSNorm epsilon")
    mlp: bool = Field(
        True,
        description="F + MLP(LN(F)) after the attention (the paper's MLP shared with GDA's block)",
    )
    mlp_ratio: float = Field(4.0, gt=0, description="MLP hidden width / out_channels")
    zero_init: bool = Field(
        False,
        description="W_o (and the MLP's last layer) start at zero: F^SFFA = 0, so fusion starts "
        "as the LiDAR-only model and the image path grows in as W_o learns",
    )
    detach_image: bool = Field(
        False,
        description="read the image maps without sending SFFA's gradient into them (the image "
        "backbone then learns from the VGA's own reading: needs model.roi_head.camera_grid)",
    )


class RMSNorm(nn.Module):
    """x / sqrt(mean(x^2) + eps) * weight over the last dimension (zero stays zero)."""

    def __init__(self, dim: int, eps: float = 1e-6):
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + self.eps) * self.weight


class SFFA(Fusion):
    """See the module docstring. forward follows `aydiv_cli.contracts.fusion.Fusion`."""

    def __init__(self, cfg: SFFAConfig, voxel_channels: int, image_channels: int, stride: int):
        super().__init__()
        if cfg.dim % cfg.heads:
            raise ValueError(f"SFFA dim {cfg.dim} is not divisible by heads {cfg.heads}")
        self.cfg, self.stride = cfg, stride
        self.out_channels, self.voxel_level = cfg.out_channels, cfg.voxel_level
        self.heads, self.head_dim = cfg.heads, cfg.dim // cfg.heads
        n = cfg.neighbourhood
        self.register_buffer(
            "offsets", neighbourhood_offsets(n, stride, cfg.spacing), persistent=False
        )
        self.q = nn.Linear(voxel_channels, cfg.dim)
        self.k = nn.Linear(image_channels, cfg.dim)
        self.v = nn.Linear(image_channels, cfg.dim)
        self.pos = nn.Parameter(torch.zeros(n * n, cfg.dim))
        nn.init.trunc_normal_(self.pos, std=0.02)
        self.norm = RMSNorm(cfg.dim, cfg.eps)
        self.out = nn.Linear(cfg.dim, cfg.out_channels, bias=False)
        self.mlp = None
        if cfg.mlp:
            c = cfg.out_channels
            self.mlp_norm = nn.LayerNorm(c)
            self.mlp = Mlp(c, max(1, round(c * cfg.mlp_ratio)))
        if cfg.zero_init:
            nn.init.zeros_(self.out.weight)
            if self.mlp is not None:
                nn.init.zeros_(self.mlp.fc2.weight)
                nn.init.zeros_(self.mlp.fc2.bias)

    def forward(
        self,
        voxel_features: torch.Tensor,
        voxel_xyz: torch.Tensor,
        voxel_batch: torch.Tensor,
        image_features: torch.Tensor,
        cameras: CameraBatch,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        V = voxel_features.shape[0]
        out = voxel_features.new_zeros(V, self.out_channels)
        uv, _, seen = project_to_cameras(voxel_xyz, voxel_batch, cameras)
        visible = seen.any(1)
        idx = visible.nonzero(as_tuple=True)[0]
        if idx.numel() == 0:
            return out, visible
        uv, seen, bidx = uv[idx], seen[idx], voxel_batch[idx].long()
        if self.cfg.detach_image:
            image_features = image_features.detach()
        feats = sample_image_features(image_features, uv, seen, bidx, self.stride, self.offsets)
        M, C, K, _ = feats.shape
        # a key is real where its camera sees the voxel and the sample lies inside the image
        pix = uv[:, :, None, :] + self.offsets.to(uv.dtype)
        size = cameras.image_size.to(uv)[bidx][:, :, None, :]  # (M, C, 1, 2)
        inside = ((pix >= -0.5) & (pix < size - 0.5)).all(-1) & seen[:, :, None]
        h, d, T = self.heads, self.head_dim, C * K
        f = feats.reshape(M, T, -1)
        # k_j = W_k f_j + b_k + pos_j and v_j = W_v f_j + b_v are never materialised per
        # sample: q.k_j = (W_k^T q).f_j + q.(b_k + pos_j), sum_j a_j v_j = W_v (sum_j a_j f_j)
        # + b_v sum_j a_j (the same numbers, K * C times fewer projections).
        q = self.q(voxel_features[idx]).view(M, h, d)
        pos = (self.pos + self.k.bias).view(K, h, d)
        if self.cfg.similarity == "relu_dot":
            qk = torch.einsum("mhd,hdc->mhc", q, self.k.weight.view(h, d, -1))
            logits = torch.einsum("mhc,mtc->mht", qk, f)
            logits = logits + torch.einsum("mhd,khd->mhk", q, pos).repeat(1, 1, C)  # t = c*K + k
            logits = torch.relu(logits)
        else:  # the keys themselves pass a ReLU, so each key is needed per sample
            k = torch.einsum("mtc,hdc->mthd", f, self.k.weight.view(h, d, -1)) + pos.repeat(C, 1, 1)
            logits = torch.einsum("mhd,mthd->mht", torch.relu(q), torch.relu(k))
        a = logits * d**-0.5 * inside.view(M, 1, T).to(logits.dtype)
        if self.cfg.normalize == "sum":
            a = a / (a.sum(-1, keepdim=True) + self.cfg.eps)
        af = torch.einsum("mht,mtc->mhc", a, f)
        attended = torch.einsum("mhc,hdc->mhd", af, self.v.weight.view(h, d, -1))
        attended = (attended + a.sum(-1, keepdim=True) * self.v.bias.view(h, d)).reshape(M, h * d)
        fused = self.out(self.norm(attended))
        if self.mlp is not None:
            fused = fused + self.mlp(self.mlp_norm(fused))
        out = out.index_copy(0, idx, fused.to(out.dtype))
        return out, visible


class SFFAFusion(FusionStage):
    """Image features aligned to the non-empty voxels of one sparse-CNN level."""

    name: ClassVar[str] = "sffa"
    Config: ClassVar[type[SFFAConfig]] = SFFAConfig

    def build(self, voxel_channels: int, image_channels: int, image_stride: int) -> SFFA:
        return SFFA(self.config, voxel_channels, image_channels, image_stride)
