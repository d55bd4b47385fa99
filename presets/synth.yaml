# The built-in synthetic world at full size: what `aydiv` trains and evaluates on a laptop.
# Objects fill the front camera's field of view out to 75 m (a KITTI-like front setting:
# every labelled object is seen by the LiDAR and the camera), with look-alike distractors
# that only the camera can tell apart.
description: synthetic driving world, 64-beam LiDAR + one 1024x512 camera, 75 m
dataset:
  name: synth
  classes: [VEHICLE, PEDESTRIAN, CYCLIST]
  splits: {train: train, val: val}
# Training (aydiv train / aydiv infer): the paper's recipe scaled to a laptop batch, with the
# schedule synth-tiny measured (two epochs over many fresh frames, lr 0.006 at two frames a
# step): 3000 steps over 3000 generated frames (generation: about 0.23 s and 1.75 MB a frame,
# 7 minutes with --workers 2). `aydiv train --preset synth --max-minutes 90 --threads 1`
# (two such runs side by side on a 2-core machine) sized 3022 steps for the full model and
# 4200 for LiDAR-only; on 200 val frames of world seed 1 they reached vehicle APH L1 0.72 /
# 0.75, mAPH L2 0.49 / 0.49 (benchmarks/results/synth-90min-r6.jsonl).
train:
  epochs: 2
  batch_size: 2
  optimizer: {name: adamw, lr: 0.006, weight_decay: 0.01}
  schedule: {name: onecycle, pct_start: 0.4, div_factor: 10, final_div_factor: 10000}
  grad_clip: 10.0
  val: {every: 2, batch_size: 4}
augment:
  # pasted and noised objects only where the front camera cannot see them (never contradicts
  # the image): the sides of the 102 m wide BEV range
  gt_sampling: {per_frame: {VEHICLE: 15, PEDESTRIAN: 10, CYCLIST: 10}, min_points: 5}
  object_noise: {translation_std: [0.25, 0.25, 0.25], rotation: [-0.157, 0.157]}
  world: {rotation: [-0.785, 0.785], flip_y: 0.5, scale: [0.95, 1.05]}
infer:
  batch_size: 4
  # each frame also seen mirrored (y -> -y), boxes merged by 3D WBF (synth-tiny's default),
  # for twice the inference time. Chosen on world seed 2 (used for no report), with round 13's
  # 110-minute checkpoints of training seed 2: vehicle APH L2 at [30, 50) / 50+ m 0.747 ->
  # 0.781 / 0.649 -> 0.689 for the full model, 0.710 -> 0.718 / 0.639 -> 0.652 for LiDAR-only
  # (benchmarks/results/synth-fusion-r14.jsonl; --tta identity turns it off)
  tta: {views: flip_y}
source:
  name: synth
  config:
    seed: 0
    frames: {train: 3000, val: 200}
    frames_per_shard: 50
    world:
      range_m: 75.0
      azimuth_deg: [-42.0, 42.0]
      objects: {car: 9.0, van: 1.5, truck: 1.0, pedestrian: 5.0, cyclist: 3.0}
      distractors: {container: 2.0, post: 1.5, mailbox: 1.0, barrier: 1.5}
    lidar: {beams: 64, azimuth_steps: 2048, max_range: 80.0, range_noise: 0.02, dropout: 0.02}
    cameras:
      - {name: front, width: 1024, height: 512, hfov_deg: 90.0, position: [1.5, 0.0, 1.6]}
depth:
  # IP-Basic kernels for this camera: 64 beams land about 4 px apart vertically (KITTI's 64
  # beams about 5 px at 1242x375); the sizes minimise RMSE on 12 frames of the train split.
  method:
    name: ip_basic
    config: &ip_basic
      {dilation_size: 3, close_size: 7, fill_size: 5, median_size: 3, blur: gaussian, blur_size: 5}
  train:
    crop: [128, 256]
    network: {channels: [8, 16, 32, 64], prefill: *ip_basic}
  eval:
    max_depth: 80.0  # the LiDAR's range: nothing is known beyond it
eval:
  metric:
    name: waymo
    config:
      classes: {VEHICLE: VEHICLE, PEDESTRIAN: PEDESTRIAN, CYCLIST: CYCLIST}
  split: val
# The full AYDIV detector at laptop sizes: the paper's 3D CNN and RoI head over the synthetic
# world's 75 m front view; GCFAT narrower than the paper's (C = 32) on the 1024x512 camera.
# The detector sized for a laptop CPU (about 2 s per 2-frame training step on one core for
# the full model): 0.2 m voxels, a 4^3 RoI grid, a small GCFAT on a 512x256 input. The
# paper's sizes are in presets/waymo.yaml.
model:
  voxel:
    point_range: [0.0, -51.2, -1.0, 76.8, 51.2, 4.0]
    voxel_size: [0.2, 0.2, 0.2]
    max_points_per_voxel: 5
    max_voxels: {train: 40000, test: 40000}
  backbone3d:
    channels: [16, 32, 48, 64]
    blocks: [1, 1, 1, 1]
    out_channels: 64
  bev:
    layer_nums: [3, 3]
    layer_strides: [1, 2]
    num_filters: [64, 96]
    upsample_strides: [2, 4]
    num_upsample_filters: [64, 64]
  rpn:
    anchors:
      VEHICLE: {size: [4.7, 2.1, 1.7], z: 0.85, matched: 0.55, unmatched: 0.4}
      PEDESTRIAN: {size: [0.9, 0.9, 1.8], z: 0.9, matched: 0.5, unmatched: 0.35}
      CYCLIST: {size: [1.9, 0.8, 1.7], z: 0.85, matched: 0.5, unmatched: 0.35}
    train: {pre_max: 4000, post_max: 256, iou: 0.8}
    test: {pre_max: 2048, post_max: 100, iou: 0.7}
  roi_head:
    grid_size: 4
    pool_levels:
      - {level: 3, query_range: [2, 2, 2], radius: 1.2, nsample: 16, mlp: [32, 32]}
      - {level: 4, query_range: [2, 2, 2], radius: 2.4, nsample: 16, mlp: [32, 32]}
    image_pool: {query_range: [2, 2, 2], radius: 2.4, nsample: 16, mlp: [32, 32]}
    shared_fc: [128, 128]
    cls_fc: [128]
    reg_fc: [128]
    sampler: {rois_per_image: 64}
    # synth-tiny's scoring (the RoI confidence^0.7 x the RPN's score^0.3, a final NMS per
    # class): after the 90-minute runs above, on world seed 1 (never used for a choice) mAPH
    # L2 0.440 -> 0.487 for the full model and 0.440 -> 0.492 for LiDAR-only, vehicle APH
    # L1 0.660 -> 0.719 and 0.669 -> 0.745 (benchmarks/results/synth-90min-r6.jsonl).
    rpn_score_weight: 0.3
    nms_per_class: true
    score_thresh: 0.1
    nms_iou: 0.1
    max_detections: 100
  image:
    size: [512, 256]
  image_backbone:
    name: gcfat
    config: {embed_dim: 16, depths: [2, 2], heads: 2, window: 4, out_channels: 32, out_stride: 4,
             depth_dim: 8, drop_path: 0.0, attn_drop: 0.0}
  fusion:
    name: sffa
    config: {heads: 1, out_channels: 32, dim: 32, voxel_level: 4}
  fusion_to_bev: true
  roi_fusion:
    name: vga
    config: {filters: 32}
