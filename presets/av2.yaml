# Argoverse 2 Sensor Dataset with the AYDIV paper's settings (its second benchmark, Table III:
# 20 head classes). Two 32-beam LiDARs merged, the seven ring cameras.
# Convert: aydiv convert --preset av2 --source-dir /data/av2/sensor --split train --split val
#
# Classes: the 20 head classes of Table III. All 26 evaluated categories (adds TRUCK,
# WHEELED_RIDER, MESSAGE_BOARD_TRAILER, WHEELED_DEVICE, WHEELCHAIR, DOG): one option,
#   --preset av2-26    (presets/av2-26.yaml: base av2, dataset.classes and the evaluated
#                       categories set to the 26; anchors and GT sampling below cover all 26)
#
# Memory of one training step on a GPU (batch 4, fp16 autocast): the dense BEV at 200 m is the
# risk. 400 m x 400 m at 0.1 m voxels is a 4000 x 4000 grid and the 3D CNN's stride 8 leaves
# a 500 x 500 BEV (7.1x the Waymo preset's 188 x 188 area); 20 classes x 2 rotations put 40
# anchors on every RPN cell, and the RPN's class map and focal loss (cells x 40 x 20) grow
# with it. Measured on CPU (fp32, one frame, benchmarks/bench_presets.py --dense-only, peak
# RSS; results/presets.jsonl): the BEV backbone + RPN + its loss take 1.71 GB at 50 m
# (125 x 125 RPN cells) and 4.48 GB at 200 m with the first BEV block at stride 2 (250 x 250
# cells), i.e. 0.79 GB fixed + 0.92 GB per 125^2 cells. So the Voxel R-CNN strides (RPN at
# stride 8, 500 x 500 cells) would need ~15.6 GB a frame in fp32, ~60 GB at batch 4: it does
# not fit 40 GB. This preset runs the BEV backbone's first block at stride 2 (layer_strides
# [2, 2], RPN at stride 16, 0.8 m cells): ~3.7 GB a frame for the dense part, + ~0.8 GB for
# the sparse 3D CNN and RoI head on a ~110 k-point sweep (whole step minus dense part at 50 m,
# LiDAR only). The image branch costs ~2.8 GB per megapixel of input (the waymo preset's
# whole step, five 960 x 640 images, measured 11.6 GB, minus its LiDAR part), so the seven
# ring cameras go in at 640 x 484 (2.2 MP; at half size, 1024 x 775, they alone would take
# ~15 GB a frame): ~6 GB. A frame then costs ~11 GB in fp32, what the waymo preset's does;
# at batch 4 with fp16 autocast (train.amp; activations stored in half precision) about
# 4 x 11 / 2 + 0.4 GB weights and AdamW state + ~2 GB CUDA context and workspace = ~24 GB:
# it fits a 40 GB card at batch 4 (batch 32 = 8 cards x 4); fp32 would need ~45 GB. For the
# stride-8 RPN use --set model.bev.layer_strides=[1,2] (+12 GB a frame) on an 80 GB card.
description: Argoverse 2 sensor dataset with the AYDIV paper's settings (20 head classes, 200 m)
dataset:
  name: av2
  classes: [REGULAR_VEHICLE, BUS, PEDESTRIAN, STOP_SIGN, BOX_TRUCK, BOLLARD, CONSTRUCTION_BARREL,
            MOTORCYCLIST, MOBILE_PEDESTRIAN_CROSSING_SIGN, MOTORCYCLE, BICYCLE, ARTICULATED_BUS,
            SCHOOL_BUS, TRUCK_CAB, CONSTRUCTION_CONE, VEHICULAR_TRAILER, SIGN, LARGE_VEHICLE,
            STROLLER, BICYCLIST]
  splits: {train: train, val: val, test: test}
source:
  name: av2
# Official evaluation: av2's DetectionCfg defaults (affinity 0.5/1/2/4 m, TP errors at 2 m,
# 101 recall samples, 150 m maximum range, 100 detections per category and frame), over the
# preset's classes; `extra_ranges_m` adds the same numbers at the paper's 200 m
# (summary keys `mCDS@200m`, `mAP@200m`, ...).
eval:
  metric:
    name: av2
    config:
      categories: [REGULAR_VEHICLE, BUS, PEDESTRIAN, STOP_SIGN, BOX_TRUCK, BOLLARD,
                   CONSTRUCTION_BARREL, MOTORCYCLIST, MOBILE_PEDESTRIAN_CROSSING_SIGN, MOTORCYCLE,
                   BICYCLE, ARTICULATED_BUS, SCHOOL_BUS, TRUCK_CAB, CONSTRUCTION_CONE,
                   VEHICULAR_TRAILER, SIGN, LARGE_VEHICLE, STROLLER, BICYCLIST]
      max_range_m: 150.0
      extra_ranges_m: [200.0]
# Depth completion: the paper completes depth with a PENet network. `learned` is our trained
# stand-in (aydiv depth train --preset av2 first; aydiv train stops with one line naming the
# missing checkpoint otherwise); ip_basic, the classical fast default, needs no training and
# is what this preset uses, so a fresh checkout trains end to end.
# Switch: --set depth.method.name=learned
depth:
  method: {name: ip_basic}
  eval:
    max_depth: 200.0
# The paper's training, read as in the waymo preset: Adam as OpenPCDet's adam_onecycle
# (adamw), lr 0.01, batch 32 (global), 100 epochs, one-cycle; OpenPCDet-style augmentation.
train:
  epochs: 100
  batch_size: 32
  optimizer: {name: adamw, lr: 0.01, weight_decay: 0.01, betas: [0.9, 0.99]}
  schedule: {name: onecycle, pct_start: 0.4, div_factor: 10, final_div_factor: 10000,
             momentum: [0.95, 0.85]}
  grad_clip: 10.0
  amp: true
  val: {every: 10, batch_size: 4}
# GT sampling per class: the frequent classes as the waymo preset (vehicles 15, people 10),
# rare classes a few so that every class is seen; objects need >= 5 points.
augment:
  gt_sampling:
    per_frame: {REGULAR_VEHICLE: 15, PEDESTRIAN: 10, BICYCLIST: 6, MOTORCYCLIST: 6, BOLLARD: 6,
                CONSTRUCTION_CONE: 6, CONSTRUCTION_BARREL: 6, SIGN: 4, STOP_SIGN: 4,
                BOX_TRUCK: 4, BUS: 4, LARGE_VEHICLE: 4, TRUCK: 4, TRUCK_CAB: 4,
                VEHICULAR_TRAILER: 4, BICYCLE: 4, MOTORCYCLE: 4}
    default_per_frame: 2
    min_points: 5
  object_noise: {translation_std: [0.25, 0.25, 0.25], rotation: [-0.157, 0.157]}
  world: {rotation: [-0.785, 0.785], flip_x: 0.5, flip_y: 0.5, scale: [0.95, 1.05]}
infer:
  batch_size: 4
# The waymo preset's detector (the paper's numbers) over AV2's 200 m: voxels 0.1 x 0.1 x 0.15 m
# over [-200, 200] m x [-200, 200] m x [-2, 4] m (the AV2 ego origin is on the rear axle, the
# ground at about z = -0.35 m), one anchor set per class.
model:
  bn_momentum: 0.01
  voxel:
    point_range: [-200.0, -200.0, -2.0, 200.0, 200.0, 4.0]
    voxel_size: [0.1, 0.1, 0.15]
    max_points_per_voxel: 5
    max_voxels: {train: 160000, test: 160000}   # a sweep has ~100 k points of both LiDARs
  backbone3d:
    channels: [16, 32, 64, 64]
    blocks: [1, 2, 2, 2]
    out_channels: 128
  bev:   # the first block at stride 2: the RPN at stride 16 (memory, see the top comment)
    layer_nums: [5, 5]
    layer_strides: [2, 2]
    num_filters: [128, 256]
    upsample_strides: [1, 2]
    num_upsample_filters: [256, 256]
  rpn:
    # Anchor (length, width, height) and centre z. Measured: the medians of the boxes of the
    # one public AV2 log (av2-api tests/unit/test_data, 11,364 boxes; REGULAR_VEHICLE,
    # PEDESTRIAN, BICYCLE, BOLLARD, BOX_TRUCK, CONSTRUCTION_CONE, MOTORCYCLE, STROLLER,
    # TRUCK_CAB, VEHICULAR_TRAILER). Estimated (no public per-class statistics): the other
    # 16, from the category definitions of the AV2 annotation guide and the measured
    # siblings (a bus as a long box truck, riders as their vehicle plus a person), centre at
    # height / 2 - 0.35 m above the ego origin. Thresholds: Waymo's for vehicles (0.55 /
    # 0.4), 0.5 / 0.35 for everything smaller.
    anchors:
      REGULAR_VEHICLE: {size: [4.14, 1.89, 1.69], z: 0.47, matched: 0.55, unmatched: 0.4}
      PEDESTRIAN: {size: [0.60, 0.71, 1.68], z: 0.47, matched: 0.5, unmatched: 0.35}
      BICYCLE: {size: [1.62, 0.50, 1.20], z: 0.36, matched: 0.5, unmatched: 0.35}
      BOLLARD: {size: [0.25, 0.21, 0.97], z: 0.23, matched: 0.5, unmatched: 0.35}
      BOX_TRUCK: {size: [9.62, 2.54, 3.54], z: 1.31, matched: 0.55, unmatched: 0.4}
      CONSTRUCTION_CONE: {size: [0.23, 0.21, 0.60], z: 0.04, matched: 0.5, unmatched: 0.35}
      MOTORCYCLE: {size: [1.76, 0.60, 1.30], z: 0.21, matched: 0.5, unmatched: 0.35}
      STROLLER: {size: [1.26, 1.14, 1.54], z: 0.29, matched: 0.5, unmatched: 0.35}
      TRUCK_CAB: {size: [8.26, 3.26, 3.21], z: 1.29, matched: 0.55, unmatched: 0.4}
      VEHICULAR_TRAILER: {size: [6.81, 2.58, 3.64], z: 1.51, matched: 0.55, unmatched: 0.4}
      BUS: {size: [12.0, 2.90, 3.30], z: 1.30, matched: 0.55, unmatched: 0.4}
      ARTICULATED_BUS: {size: [18.0, 2.90, 3.30], z: 1.30, matched: 0.55, unmatched: 0.4}
      SCHOOL_BUS: {size: [11.0, 2.50, 3.20], z: 1.25, matched: 0.55, unmatched: 0.4}
      LARGE_VEHICLE: {size: [6.50, 2.40, 2.90], z: 1.10, matched: 0.55, unmatched: 0.4}
      TRUCK: {size: [10.0, 2.60, 3.50], z: 1.40, matched: 0.55, unmatched: 0.4}
      MESSAGE_BOARD_TRAILER: {size: [3.00, 2.00, 3.00], z: 1.15, matched: 0.55, unmatched: 0.4}
      MOTORCYCLIST: {size: [1.80, 0.80, 1.70], z: 0.50, matched: 0.5, unmatched: 0.35}
      BICYCLIST: {size: [1.80, 0.70, 1.70], z: 0.50, matched: 0.5, unmatched: 0.35}
      WHEELED_RIDER: {size: [1.20, 0.60, 1.60], z: 0.45, matched: 0.5, unmatched: 0.35}
      WHEELED_DEVICE: {size: [1.00, 0.50, 1.00], z: 0.15, matched: 0.5, unmatched: 0.35}
      WHEELCHAIR: {size: [1.20, 0.70, 1.30], z: 0.30, matched: 0.5, unmatched: 0.35}
      DOG: {size: [0.80, 0.30, 0.60], z: -0.05, matched: 0.5, unmatched: 0.35}
      CONSTRUCTION_BARREL: {size: [0.60, 0.60, 1.00], z: 0.15, matched: 0.5, unmatched: 0.35}
      MOBILE_PEDESTRIAN_CROSSING_SIGN: {size: [0.50, 0.50, 1.10], z: 0.20, matched: 0.5,
                                        unmatched: 0.35}
      SIGN: {size: [0.20, 0.90, 0.90], z: 1.90, matched: 0.5, unmatched: 0.35}
      STOP_SIGN: {size: [0.15, 0.75, 0.75], z: 1.80, matched: 0.5, unmatched: 0.35}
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
    size: [640, 484]   # the 2048 x 1550 ring cameras at 0.31x (memory, see the top comment)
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
