# A tiny synthetic world for the README's first command, CI smoke runs and plugin
# experiments: a few CPU minutes from nothing to a scored detector.
description: tiny synthetic world (32-beam LiDAR, one 256x128 camera, 30 m) for fast CPU runs
base: synth
dataset:
  name: synth-tiny
# 1280 two-frame steps (two epochs) over 1280 generated frames (generation is cheap: about
# 25 s), so that the detector learns the world rather than memorising it: on 200 val frames
# 640 steps over 1024 frames reached mAP L2 0.28 where 512 steps over the former 64 frames
# reached 0.19 (benchmarks/results/synth-tiny-preset.jsonl); on world seed 0 (1024 frames,
# the scoring below), 1280 steps at lr 0.006 reached mAPH L2 0.409 where 1024 steps at lr
# 0.003 reached 0.381 (benchmarks/results/synth-tiny-schedule.jsonl). Validation once,
# after the last step. The README's train + infer + eval: 8.4 minutes on an idle 2-core
# machine.
train:
  epochs: 2  # 640 steps each
  batch_size: 2
  optimizer: {lr: 0.006}
  log_every: 16
  val: {every: 2, batch_size: 4}
augment:
  gt_sampling: {per_frame: {VEHICLE: 10, PEDESTRIAN: 10, CYCLIST: 10}, min_points: 5}
infer:
  batch_size: 4
  # each frame also seen mirrored (y -> -y), boxes merged by 3D WBF, for twice the inference
  # time: world seed 0 mAPH L2 0.404 -> 0.422, vehicle APH L1 0.539 -> 0.591
  # (benchmarks/results/synth-tiny-preset.jsonl; --tta identity turns it off)
  tta: {views: flip_y}
source:
  name: synth
  config:
    frames: {train: 1280, val: 200}
    frames_per_shard: 16
    world:
      range_m: 30.0
      azimuth_deg: [-50.0, 50.0]
      objects: {car: 2.0, van: 0.0, truck: 0.0, pedestrian: 1.5, cyclist: 1.0}
      distractors: {container: 0.5, post: 0.5, mailbox: 0.0, barrier: 0.5}
    lidar: {beams: 32, azimuth_steps: 512, max_range: 35.0}
    cameras:
      - {name: front, width: 256, height: 128, hfov_deg: 90.0}
depth:
  # 32 beams land about 2 px apart in this 256x128 image: smaller kernels than the paper's
  # (tuned by RMSE on 12 train frames).
  method:
    name: ip_basic
    config: &ip_basic
      {dilation_size: 3, close_size: 5, fill_size: 7, median_size: 3, blur: gaussian, blur_size: 3}
  train:
    steps: 600  # about 2 minutes on one CPU core
    crop: [64, 128]
    max_depth: 35.0
    network: {channels: [8, 16, 32, 64], prefill: *ip_basic}
  eval:
    max_depth: 35.0  # the LiDAR's range
# The detector at toy sizes (coarse voxels, few channels, a 4^3 RoI grid): a training step
# on two frames takes well under a second on one CPU core.
model:
  bn_momentum: 0.1
  voxel:
    point_range: [0.0, -25.6, -1.0, 32.0, 25.6, 3.0]
    voxel_size: [0.2, 0.2, 0.125]
    max_points_per_voxel: 5
    max_voxels: {train: 16000, test: 16000}
  backbone3d:
    channels: [8, 16, 32, 32]
    blocks: [1, 1, 1, 1]
    out_channels: 32
  bev:
    layer_nums: [1, 1]
    layer_strides: [1, 2]
    num_filters: [32, 64]
    upsample_strides: [2, 4]
    num_upsample_filters: [32, 32]
  rpn:
    anchors:
      VEHICLE: {size: [4.7, 2.0, 1.65], z: 0.85, matched: 0.55, unmatched: 0.4}
      PEDESTRIAN: {size: [0.9, 0.9, 1.8], z: 0.9, matched: 0.5, unmatched: 0.35}
      CYCLIST: {size: [1.9, 0.8, 1.7], z: 0.85, matched: 0.5, unmatched: 0.35}
    train: {pre_max: 2000, post_max: 128, iou: 0.8}
    test: {pre_max: 1000, post_max: 50, iou: 0.7}
  roi_head:
    grid_size: 4
    pool_levels:
      - {level: 3, query_range: [1, 1, 1], radius: 1.2, nsample: 8, mlp: [16, 16]}
      - {level: 4, query_range: [1, 1, 1], radius: 2.4, nsample: 8, mlp: [16, 16]}
    image_pool: {query_range: [1, 1, 1], radius: 2.4, nsample: 8, mlp: [16, 16]}
    shared_fc: [64, 64]
    cls_fc: [64]
    reg_fc: [64]
    dropout: 0.0
    sampler: {rois_per_image: 64}
    # Scoring, chosen on world seed 0's quick-start weights (mAPH L2 0.269 with Voxel R-CNN's
    # RoI confidence alone and class-agnostic NMS): the short schedule leaves the RoI
    # confidence a weaker ranker than the RPN's score, and their geometric blend RoI^0.7 *
    # RPN^0.3 gave 0.365 (0.357 at 0.5, 0.327 at 0.7); the final NMS per class keeps the
    # cyclists that a pedestrian box beside them suppressed (cyclist AP L1 0.30 -> 0.35):
    # 0.381 (benchmarks/results/synth-tiny-scoring.jsonl).
    rpn_score_weight: 0.3
    nms_per_class: true
    score_thresh: 0.1
    max_detections: 50
  image:
    size: [256, 128]
  # the full AYDIV model at toy sizes; LiDAR only: --set model.image_backbone.name=none
  # --set model.fusion.name=none --set model.roi_fusion.name=none
  image_backbone:
    name: gcfat
    config: {embed_dim: 8, depths: [1, 2], heads: 2, window: 4, out_channels: 16, out_stride: 4,
             depth_dim: 8, drop_path: 0.0}
  fusion:
    name: sffa
    config: {out_channels: 16, dim: 16, heads: 1, neighbourhood: 3, voxel_level: 4}
  fusion_to_bev: true
  roi_fusion:
    name: vga
    config: {filters: 32, gate_hidden: 16}
