"""The contracts of every stage kind, one module per kind (named after the kind).

    source          SourceStage, WorkUnit           dataset -> Frames (`aydiv convert`)
    depth           DepthStage                      sparse depth -> dense depth
    image_backbone  ImageBackboneStage, ImageBackbone
    fusion          FusionStage, Fusion             voxel <- image (SFFA)
    roi_fusion      RoIFusionStage, RoIFusion       RoI-grid LiDAR + image (VGA)
    metric          MetricStage, MetricResult, Curve
    cameras         CameraBatch: what flows between the detector's image parts

A stage class states what it consumes and produces as class attributes (`needs_source_dir`,
`needs_image`, `needs_training`, `provides_features`, `uses_depth`, `adds_features`,
`uses_image`, `needs_cameras`, `has_breakdown`), so core code reads a capability from the
class, never from the stage's name and never by building it.
"""
