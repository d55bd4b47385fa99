# Waymo Open Dataset v2 (parquet components), five LiDARs and five cameras: the paper's
# main benchmark and its numbers (docs/ARCHITECTURE.md, Presets).
# Convert: aydiv convert --preset waymo --source-dir /data/waymo_v2 --workers 16
description: Waymo Open Dataset v2 with the AYDIV paper's settings (VEH, PED, CYC)
dataset:
  name: waymo
  classes: [VEHICLE, PEDESTRIAN, CYCLIST]
  splits: {train: training, val: validation, test: testing}
# The paper's training: Adam (read as OpenPCDet's adam_onecycle, i.e. decoupled weight
# decay = adamw), lr 0.01, batch 32 (global, over all torchrun processes), 100 epochs,
# one-cycle; OpenPCDet's Waymo augmentation (GT sampling 15/10/10 objects with >= 5 points,
# x and y flips, +-45 deg rotation, 0.95-1.05 scaling) plus per-object noise.
train:
  epochs: 100
  batch_size: 32
  optimizer: {name: adamw, lr: 0.01, weight_decay: 0.01, betas: [0.9, 0.99]}
  schedule: {name: onecycle, pct_start: 0.4, div_factor: 10, final_div_factor: 10000,
             momentum: [0.95, 0.85]}
  grad_clip: 10.0
  amp: auto  # CUDA float16 mixed precision; float32 on a CPU (train.amp: true = bfloat16 there)
  val: {every: 10, batch_size: 4}
augment:
  gt_sampling: {per_frame: {VEHICLE: 15, PEDESTRIAN: 10, CYCLIST: 10}, min_points: 5}
  object_noise: {translation_std: [0.25, 0.25, 0.25], rotation: [-0.157, 0.157]}
  world: {rotation: [-0.785, 0.785], flip_x: 0.5, flip_y: 0.5, scale: [0.95, 1.05]}
infer:
  batch_size: 4
source:
  name: waymo
# The detector with the paper's numbers: voxels 0.1 x 0.1 x 0.15 m over the Waymo convention's
# [-75.2, 75.2] m x [-75.2, 75.2] m x [-2, 4] m, a 16/32/64/64 sparse 3D CNN, GCFAT with 8
# heads, C = 64, window 7 and attention dropout 0.3, one-head SFFA, a 6^3 RoI grid with a
# 64-filter VGA MLP, 128 RoIs at 1:1, NMS 0.7 -> top 100 proposals, NMS 0.1 after refinement.
# Where the paper gives no number the values are Voxel R-CNN's / OpenPCDet's Waymo configs.
model:
  bn_momentum: 0.01
  voxel:
    point_range: [-75.2, -75.2, -2.0, 75.2, 75.2, 4.0]
    voxel_size: [0.1, 0.1, 0.15]
    max_points_per_voxel: 5
    max_voxels: {train: 150000, test: 150000}
  backbone3d:
    channels: [16, 32, 64, 64]
    blocks: [1, 2, 2, 2]
    out_channels: 128
  bev:
    layer_nums: [5, 5]
    layer_strides: [1, 2]
    num_filters: [128, 256]
    upsample_strides: [1, 2]
    num_upsample_filters: [256, 256]
  rpn:
    anchors:
      VEHICLE: {size: [4.7, 2.1, 1.7], z: 0.85, matched: 0.55, unmatched: 0.4}
      PEDESTRIAN: {size: [0.91, 0.86, 1.73], z: 0.865, matched: 0.5, unmatched: 0.35}
      CYCLIST: {size: [1.78, 0.84, 1.78], z: 0.89, matched: 0.5, unmatched: 0.35}
    train: {pre_max: 9000, post_max: 512, iou: 0.8}
    test: {pre_max: 4096, post_max: 100, iou: 0.7}
  roi_head:
    grid_size: 6
    pool_levels:
      - {level: 2, query_range: [4, 4, 4], radius: 0.4, nsample: 16, mlp: [32, 32]}
      - {level: 3, query_range: [4, 4, 4], radius: 0.8, nsample: 16, mlp: [32, 32]}
      - {level: 4, query_range: [4, 4, 4], radius: 1.6, nsample: 16, mlp: [32, 32]}
    image_pool: {query_range: [4, 4, 4], radius: 1.6, nsample: 16, mlp: [32, 32]}
    shared_fc: [256, 256]
    cls_fc: [256, 256]
    reg_fc: [256, 256]
    dropout: 0.3
    sampler: {rois_per_image: 128, fg_fraction: 0.5, fg_thresh: 0.55, bg_thresh: 0.55}
    score_thresh: 0.1
    nms_iou: 0.1
    max_detections: 500
  image:
    size: [960, 640]   # 1920x1280 front cameras at half size; 1920x886 side cameras -> 960x443
  image_backbone:
    name: gcfat
    config: {embed_dim: 64, depths: [2, 2, 6, 2], heads: 8, window: 7, attn_drop: 0.3}
  fusion:
    name: sffa
    config: {heads: 1, out_channels: 64, dim: 64, voxel_level: 4}
  fusion_to_bev: true
  roi_fusion:
    name: vga
    config: {filters: 64}
