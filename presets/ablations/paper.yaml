# The AYDIV paper's component study, one row per trained model:
#   Table 4 (components): GCFAT / SFFA / VGA switched off one at a time, and the Voxel R-CNN
#     base they are added to;
#   Table 5 (image backbone): GCFAT (image + completed depth) against SwinV2 and GC ViT,
#     both without depth, each with SFFA + VGA;
#   rows the paper lacks: concatenation instead of VGA's gated fusion, and GCFAT's depth
#     input from each depth method (IP-Basic, the learned network, raw sparse LiDAR depth).
# Each row names every switch it relies on, so the matrix means the same on any preset.
# A row that switches a stage keeps the preset's settings the two stages share
# (keep_shared_config): e.g. gcvit gets gcfat's embed_dim, depths, heads and window.
description: >-
  AYDIV component study (paper Tables 4 and 5) plus rows the paper lacks (concat fusion,
  each depth method)
reference: full
keep_shared_config: true
rows:
  full: [model.image_backbone.name=gcfat, model.fusion.name=sffa, model.roi_fusion.name=vga]
  no_sffa: [model.image_backbone.name=gcfat, model.fusion.name=none, model.roi_fusion.name=vga]
  no_gcfat: [model.image_backbone.name=conv, model.fusion.name=sffa, model.roi_fusion.name=vga]
  lidar_only:
    [model.image_backbone.name=none, model.fusion.name=none, model.roi_fusion.name=none]
  swinv2: [model.image_backbone.name=swinv2, model.fusion.name=sffa, model.roi_fusion.name=vga]
  gcvit: [model.image_backbone.name=gcvit, model.fusion.name=sffa, model.roi_fusion.name=vga]
  concat: [model.image_backbone.name=gcfat, model.fusion.name=sffa, model.roi_fusion.name=concat]
  depth_ip_basic:
    [model.image_backbone.name=gcfat, model.fusion.name=sffa, model.roi_fusion.name=vga,
     depth.method.name=ip_basic]
  depth_learned:
    [model.image_backbone.name=gcfat, model.fusion.name=sffa, model.roi_fusion.name=vga,
     depth.method.name=learned]
  depth_sparse:
    [model.image_backbone.name=gcfat, model.fusion.name=sffa, model.roi_fusion.name=vga,
     depth.method.name=none]
tables:
  - title: "Table 4: components"
    rows: [full, no_sffa, no_gcfat, lidar_only]
    note: >-
      no_sffa: image features reach the RoI head straight from the camera maps (VGA's image
      grid), not through SFFA; no_gcfat: a plain CNN image encoder of the same sizes;
      lidar_only: the Voxel R-CNN base.
  - title: "Table 5: image backbone"
    rows: [full, swinv2, gcvit]
    note: SwinV2 and GC ViT get no depth input; all three with SFFA + VGA.
  - title: "Beyond the paper"
    rows: [full, concat, depth_ip_basic, depth_learned, depth_sparse]
    note: >-
      concat: MLP(concat(F_L, F_S)) instead of VGA's gated fusion; depth_*: GCFAT's depth
      input from IP-Basic, the learned completion network (trained inside the ablation
      directory, one per seed), or the raw sparse LiDAR depth (depth.method none).
