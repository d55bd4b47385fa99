"""Parts shared by every image backbone: configs, stem, blocks, downsampling, multi-scale merge.

All backbones share one stem (`PatchEmbed`, stride 4), the stage layout (stage i has
`embed_dim * 2**i` channels at stride `4 * 2**i`), one transformer block (`Block`, on
`model.attention.WindowAttention`) and one multi-scale merge (`MultiScaleMerge`), so the
ablation rows differ only in what the paper varies.

Feature-grid convention (kept exactly by every op here, see `model.projection`): cell j of
a stride-s map is centred at input pixel `s * j + (s - 1) / 2`. Stride-2 ops are therefore
kernel-4 / padding-1 convolutions, kernel-2 convolutions, 2x2 merges or 2x2 average pools,
and upsampling uses the exact power-of-two factor; a map of an (H, W) input at stride s has
size (H // s, W // s).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from pydantic import Field, model_validator
from torch import nn

from aydiv_cli.model.attention import WindowAttention
from aydiv_cli.registry import StageConfig

_TINY = {"embed_dim": 16, "heads": 2, "window": 4, "depths": [2, 2], "out_channels": 16}
#: toy configs of every backbone (synth-tiny's GCFAT sizes), for tests and benchmarks
TINY_CONFIGS: dict[str, dict] = {
    "gcfat": {**_TINY, "depth_dim": 8},
    "gcvit": _TINY,
    "swinv2": _TINY,
    "conv": {k: _TINY[k] for k in ("embed_dim", "depths", "out_channels")},
}


class BackboneSizeConfig(StageConfig):
    """Sizes every image backbone shares (defaults: the paper's GCFAT, C = 64)."""

    embed_dim: int = Field(64, ge=4, description="C: channels of stage 1; stage i has C * 2^i")
    depths: list[int] = Field(
        default_factory=lambda: [2, 2, 6, 2],
        min_length=1,
        description="blocks per stage (stage i at stride 4 * 2^i)",
    )
    out_channels: int = Field(64, ge=1, description="channels of the merged output map")
    out_stride: int = Field(4, description="stride of the merged output map (power of 2, >= 4)")

    @model_validator(mode="after")
    def _check_sizes(self):
        if any(d < 1 for d in self.depths):
            raise ValueError("depths: every stage needs at least one block")
        strides = [4 * 2**i for i in range(len(self.depths))]
        if self.out_stride not in strides:
            raise ValueError(f"out_stride must be one of the stage strides {strides}")
        return self

    def dims(self) -> list[int]:
        return [self.embed_dim * 2**i for i in range(len(self.depths))]

    def strides(self) -> list[int]:
        return [4 * 2**i for i in range(len(self.depths))]


class TransformerConfig(BackboneSizeConfig):
    """Sizes of the window-attention backbones (paper: 8 heads, window 7, attn. dropout 0.3)."""

    heads: int | list[int] = Field(8, description="attention heads (one value or one per stage)")
    window: int = Field(7, ge=1, description="window side in tokens, at every stage's scale")
    mlp_ratio: float = Field(4.0, gt=0, description="MLP hidden width / token channels")
    attn_drop: float = Field(0.3, ge=0, lt=1, description="attention dropout")
    drop: float = Field(0.0, ge=0, lt=1, description="dropout after projections and MLPs")
    drop_path: float = Field(0.1, ge=0, lt=1, description="stochastic depth of the last block")

    @model_validator(mode="after")
    def _check_heads(self):
        heads = self.stage_heads()
        if len(heads) != len(self.depths):
            raise ValueError("heads: give one value or one per stage")
        for dim, h in zip(self.dims(), heads, strict=True):
            if h < 1 or dim % h:
                raise ValueError(f"heads: {h} heads do not divide a stage of {dim} channels")
        return self

    def stage_heads(self) -> list[int]:
        return [self.heads] * len(self.depths) if isinstance(self.heads, int) else self.heads

    def drop_paths(self) -> list[list[float]]:
        """Stochastic depth rising linearly over all blocks to `drop_path` (Swin / GC ViT)."""
        total = sum(self.depths)
        rates = [self.drop_path * i / max(total - 1, 1) for i in range(total)]
        out, k = [], 0
        for d in self.depths:
            out.append(rates[k : k + d])
            k += d
        return out


class LayerNorm2d(nn.LayerNorm):
    """LayerNorm over the channels of a (N, C, H, W) map."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)


class DropPath(nn.Module):
    """Stochastic depth: drops the whole residual branch of a sample (training only)."""

    def __init__(self, p: float = 0.0):
        super().__init__()
        self.p = p

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.p == 0.0:
            return x
        keep = x.new_empty((x.shape[0],) + (1,) * (x.dim() - 1)).bernoulli_(1 - self.p)
        return x * keep / (1 - self.p)


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int, drop: float = 0.0):
        super().__init__()
        self.fc1, self.fc2 = nn.Linear(dim, hidden), nn.Linear(hidden, dim)
        self.act, self.drop = nn.GELU(), nn.Dropout(drop)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.drop(self.fc2(self.drop(self.act(self.fc1(x)))))


def down_conv(cin: int, cout: int, bias: bool = True) -> nn.Conv2d:
    """Stride-2 convolution that keeps the cell-centre convention (kernel 4, padding 1)."""
    return nn.Conv2d(cin, cout, 4, stride=2, padding=1, bias=bias)


class PatchEmbed(nn.Module):
    """The shared stride-4 stem: two stride-2 convolutions with LayerNorm and GELU."""

    def __init__(self, in_channels: int, dim: int):
        super().__init__()
        mid = max(dim // 2, 1)
        self.body = nn.Sequential(
            down_conv(in_channels, mid), LayerNorm2d(mid), nn.GELU(), down_conv(mid, dim)
        )
        self.norm = LayerNorm2d(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.norm(self.body(x))


class SqueezeExcite(nn.Module):
    def __init__(self, dim: int, ratio: float = 0.25):
        super().__init__()
        hidden = max(int(dim * ratio), 1)
        self.fc = nn.Sequential(
            nn.Linear(dim, hidden, bias=False), nn.GELU(), nn.Linear(hidden, dim, bias=False)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * torch.sigmoid(self.fc(x.mean((2, 3))))[:, :, None, None]


class FusedMBConv(nn.Module):
    """GC ViT's Fused-MBConv: x + conv1x1(SE(GELU(depthwise conv3x3(x))))."""

    def __init__(self, dim: int):
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(dim, dim, 3, padding=1, groups=dim, bias=False),
            nn.GELU(),
            SqueezeExcite(dim),
            nn.Conv2d(dim, dim, 1, bias=False),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.body(x)


class ReduceSize(nn.Module):
    """GC ViT's downsampling between stages: LN, Fused-MBConv, stride-2 conv, LN (N, C, H, W)."""

    def __init__(self, dim: int, out: int):
        super().__init__()
        self.norm1 = LayerNorm2d(dim)
        self.conv = FusedMBConv(dim)
        self.reduce = down_conv(dim, out, bias=False)
        self.norm2 = LayerNorm2d(out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.norm2(self.reduce(self.conv(self.norm1(x))))


class Block(nn.Module):
    """Transformer block on the shared window attention, over (B, H, W, C) maps.

    pre-norm (GC ViT): x + DP(attn(LN(x))), x + DP(MLP(LN(x)));
    res-post-norm (Swin V2): x + DP(LN(attn(x))), x + DP(LN(MLP(x))).
    `global_query` blocks take the stage's global queries (GDA / GC ViT global attention).
    """

    def __init__(
        self,
        dim: int,
        heads: int,
        window: int,
        *,
        mlp_ratio: float = 4.0,
        attn_drop: float = 0.0,
        drop: float = 0.0,
        drop_path: float = 0.0,
        cosine: bool = False,
        global_query: bool = False,
        post_norm: bool = False,
        shift: int = 0,
    ):
        super().__init__()
        self.global_query, self.post_norm, self.shift = global_query, post_norm, shift
        self.norm1, self.norm2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.attn = WindowAttention(
            dim,
            heads,
            window,
            cosine=cosine,
            global_query=global_query,
            attn_drop=attn_drop,
            proj_drop=drop,
        )
        self.mlp = Mlp(dim, int(dim * mlp_ratio), drop)
        self.drop_path = DropPath(drop_path)

    def forward(self, x: torch.Tensor, q_global: torch.Tensor | None = None) -> torch.Tensor:
        q = q_global if self.global_query else None
        if self.post_norm:
            x = x + self.drop_path(self.norm1(self.attn.forward_map(x, self.shift, q)))
            return x + self.drop_path(self.norm2(self.mlp(x)))
        x = x + self.drop_path(self.attn.forward_map(self.norm1(x), self.shift, q))
        return x + self.drop_path(self.mlp(self.norm2(x)))


def resize_to_grid(
    x: torch.Tensor, src_stride: int, dst_stride: int, size: tuple[int, int]
) -> torch.Tensor:
    """Resample a stride-`src` map onto the stride-`dst` grid of `size`, keeping cell centres.

    Coarser maps are upsampled bilinearly by the exact factor, finer ones average-pooled;
    the result is then cropped / edge-padded to `size` (odd input sizes).
    """
    if src_stride > dst_stride:
        f = src_stride // dst_stride
        x = F.interpolate(
            x, scale_factor=f, mode="bilinear", align_corners=False, recompute_scale_factor=False
        )
    elif src_stride < dst_stride:
        x = F.avg_pool2d(x, dst_stride // src_stride)
    x = x[:, :, : size[0], : size[1]]
    ph, pw = size[0] - x.shape[2], size[1] - x.shape[3]
    if ph > 0 or pw > 0:
        x = F.pad(x, (0, pw, 0, ph), mode="replicate")
    return x


class MultiScaleMerge(nn.Module):
    """FPN-style merge of every stage's output into one map at `out_stride`.

    1x1 lateral convolutions to `out_channels`, resampled onto the output grid
    (`resize_to_grid`), summed, then a 3x3 convolution and a channel LayerNorm.
    """

    def __init__(self, dims: list[int], strides: list[int], out_channels: int, out_stride: int):
        super().__init__()
        self.strides, self.out_stride = strides, out_stride
        self.laterals = nn.ModuleList(nn.Conv2d(d, out_channels, 1) for d in dims)
        self.fuse = nn.Conv2d(out_channels, out_channels, 3, padding=1)
        self.norm = LayerNorm2d(out_channels)

    def forward(self, feats: list[torch.Tensor], size: tuple[int, int]) -> torch.Tensor:
        out = None
        for lateral, f, s in zip(self.laterals, feats, self.strides, strict=True):
            y = resize_to_grid(lateral(f), s, self.out_stride, size)
            out = y if out is None else out + y
        return self.norm(self.fuse(out))


def output_size(images: torch.Tensor, stride: int) -> tuple[int, int]:
    return images.shape[-2] // stride, images.shape[-1] // stride


def init_weights(module: nn.Module) -> None:
    """Truncated-normal linear layers, Kaiming convolutions, unit norms (Swin / GC ViT)."""
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.trunc_normal_(m.weight, std=0.02)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, (nn.LayerNorm, nn.BatchNorm2d)):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)


def encode_cameras(backbone: nn.Module, cameras) -> torch.Tensor:
    """Run an image backbone over the valid cameras of a `CameraBatch`: (B, C, Ci, h, w).

    Cameras are flattened to (B * C, 3, H, W) and only the `valid` ones are encoded (so
    padded camera slots cost nothing and do not enter BatchNorm statistics); padded slots
    get zero features. The depth map is passed when the backbone `uses_depth` (it must be
    present then).
    """
    B, C = cameras.valid.shape
    H, W = cameras.images.shape[-2:]
    valid = cameras.valid.reshape(-1).to(cameras.images.device)
    images = cameras.images.reshape(B * C, *cameras.images.shape[2:])[valid]
    depth = None
    if backbone.uses_depth:
        if cameras.depth is None:
            raise ValueError("the image backbone uses depth but the batch carries no depth maps")
        depth = cameras.depth.reshape(B * C, *cameras.depth.shape[2:])[valid]
    feats = backbone(images, depth)
    out = feats.new_zeros(B * C, *feats.shape[1:])
    out = out.index_copy(0, valid.nonzero(as_tuple=True)[0], feats)
    return out.view(B, C, *feats.shape[1:])
