"""What the image backbones share: configs, stem, blocks, multi-scale merge (`common`) and the
GC ViT architecture (`gcvit`), which two stages build (`gcfat` with depth queries, `gcvit`
with image queries). Each backbone stage lives whole in `stages/image_backbone/<name>.py`.

Each maps images (N, 3, H, W) [+ depth (N, 1, H, W)] to one feature map
(N, out_channels, H // stride, W // stride).
"""
