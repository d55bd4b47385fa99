"""Depth maps per camera: sparse LiDAR projection, completion stages, the depth cache.

Modules (imported on demand, so that loading a preset does not import torch or OpenCV):

- `sparse`: `sparse_depth(points, camera)` (nearest point per pixel), `holdout_depth(...)`
- `ip_basic`: the classical completion (`ip_basic`, `nearest_fill`); `network` / `train`: the
  learned one; `weights`: its checkpoints; `config`: the preset's `depth:` section (the stage
  contract is `aydiv_cli.contracts.depth`, the stages live in `stages/depth/`)
- `cache`: the depth cache (`DepthCache.open / find / get / frame`); `build`: writes it
- `maps`: what a data pipeline calls: `make_stage(loaded)`, `depth_for_frame(frame, cache, stage)`
- `metrics` / `evaluate`: KITTI depth metrics; `viz`: pictures
"""
