"""Readers shared by the dataset source stages (KITTI, Argoverse 2, Waymo Open Dataset v2).

The stages themselves live in `aydiv_stages.sources.{kitti,av2,waymo}`; this package holds
what they share and the format maths, one module per dataset format:

- `common`: bad-file errors, label tables, image headers, points-in-box counts, work units.
- `kitti_format`: calib / label_2 parsing and the rectified-camera -> velodyne conversion.
- `av2_format`: feather tables, scalar-first quaternions, poses, camera synchronisation.
- `waymo_format`: v2 column names, enums, transforms, the camera frame -> OpenCV.
- `waymo_range`: range image <-> points (the reader's maths and its inverse).
- `parquet_stream`: bounded-memory reading of v2 component files by frame timestamp.

(`aydiv_cli.testing` writes synthetic scenes in each native layout, for tests and benchmarks.)
"""
