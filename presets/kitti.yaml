# KITTI 3D object detection (velodyne + image_2) with Voxel R-CNN's KITTI settings
# (OpenPCDet tools/cfgs/kitti_models/voxel_rcnn_car.yaml, extended to the three classes with
# OpenPCDet's 3-class anchors and GT sampling) and the AYDIV fusion stages.
# Convert (train/val from ImageSets/train.txt, val.txt; testing = all of testing/):
#   aydiv convert --preset kitti --source-dir /data/kitti --split train --split val --split testing
description: KITTI 3D object (Car, Pedestrian, Cyclist), velodyne + image_2, Voxel R-CNN settings
dataset:
  name: kitti
  classes: [Car, Pedestrian, Cyclist]
  splits: {train: train, val: val, test: testing}
source:
  name: kitti
  config:
    cameras: [image_2]
# KITTI's evaluation: AP_R40 of 3D and BEV boxes at easy / moderate / hard (IoU 0.7 Car,
# 0.5 Pedestrian / Cyclist), and AP_R11 as the KITTI server also reports it (keys `moderate`
# vs `moderate_R40`); headline Car_3d/moderate_R40.
eval:
  metric:
    name: kitti
    config: {main_class: Car, camera: image_2}
# Depth completion: the paper completes depth with a PENet network (trained on KITTI depth
# completion). `learned` is our trained stand-in (aydiv depth train --preset kitti first;
# aydiv train stops with one line naming the missing checkpoint otherwise); ip_basic with
# its published defaults, which were tuned on exactly this sensor (64 beams, 1242 x 375), is
# the fast classical default used here. Switch: --set depth.method.name=learned
depth:
  method: {name: ip_basic}
# Voxel R-CNN on KITTI: adam_onecycle (adamw) lr 0.01, weight decay 0.01, batch 16 (2 per GPU
# on 8 GPUs), 80 epochs, one-cycle (pct_start 0.4, div_factor 10), gradient clip 10.
train:
  epochs: 80
  batch_size: 16
  optimizer: {name: adamw, lr: 0.01, weight_decay: 0.01, betas: [0.9, 0.99]}
  schedule: {name: onecycle, pct_start: 0.4, div_factor: 10, final_div_factor: 10000,
             momentum: [0.95, 0.85]}
  grad_clip: 10.0
  amp: true
  val: {every: 10, batch_size: 4}
# OpenPCDet's KITTI augmentation: GT sampling (Car 20, Pedestrian 15, Cyclist 15 with >= 5
# points), a mirror across the x axis (flip_y), +-45 deg rotation, 0.95-1.05 scaling.
augment:
  gt_sampling: {per_frame: {Car: 20, Pedestrian: 15, Cyclist: 15}, min_points: 5}
  world: {rotation: [-0.785, 0.785], flip_x: 0.0, flip_y: 0.5, scale: [0.95, 1.05]}
infer:
  batch_size: 4
# Voxel R-CNN's KITTI detector: [0, 70.4] m x [-40, 40] m x [-3, 1] m in 0.05 x 0.05 x 0.1 m
# voxels (1408 x 1600 x 40), 16/32/64/64 sparse 3D CNN, 64/128 BEV filters, 6^3 RoI grid
# pooled from conv2-4 at 0.4 / 0.8 / 1.6 m, 128 RoIs at 1:1, NMS 0.7 (test 1024 -> 100).
model:
  bn_momentum: 0.01
  voxel:
    point_range: [0.0, -40.0, -3.0, 70.4, 40.0, 1.0]
    voxel_size: [0.05, 0.05, 0.1]
    max_points_per_voxel: 5
    max_voxels: {train: 16000, test: 40000}
  backbone3d:
    channels: [16, 32, 64, 64]
    blocks: [1, 2, 2, 2]
    out_channels: 128
  bev:
    layer_nums: [5, 5]
    layer_strides: [1, 2]
    num_filters: [64, 128]
    upsample_strides: [1, 2]
    num_upsample_filters: [128, 128]
  rpn:
    # OpenPCDet's KITTI anchors (l, w, h); centre z: Car at its bottom -1.78 m + h/2, as
    # OpenPCDet places it; Pedestrian / Cyclist on the ground (-1.73 m, the LiDAR height)
    # + h/2 (OpenPCDet's -0.6 m bottom only moves the regression origin: assignment is BEV).
    anchors:
      Car: {size: [3.9, 1.6, 1.56], z: -1.0, matched: 0.6, unmatched: 0.45}
      Pedestrian: {size: [0.8, 0.6, 1.73], z: -0.865, matched: 0.5, unmatched: 0.35}
      Cyclist: {size: [1.76, 0.6, 1.73], z: -0.865, matched: 0.5, unmatched: 0.35}
    train: {pre_max: 9000, post_max: 512, iou: 0.8}
    test: {pre_max: 1024, post_max: 100, iou: 0.7}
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
    score_thresh: 0.3
    nms_iou: 0.1
    max_detections: 100
  image:
    size: [1242, 375]   # image_2 at full size (frames vary by a few pixels: 1224-1242 wide)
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
