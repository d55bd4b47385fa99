"""Testing tools: save frames (normally synthetic: `aydiv_cli.synth.SynthWorld`) in each
dataset's native layout (KITTI, Argoverse 2, Waymo v2), so source stages, built-in or a
plugin's, can be round-tripped and benchmarked on files we may write.

Not a user command: each writer is the inverse of its
reader's conventions and records the choices a real dataset would have made for it (which
boxes are labelled, camera timestamps, the LiDAR layout). Category tables map the synthetic
world's categories to each dataset's own.
"""

from aydiv_cli.testing.av2 import SYNTH_TO_AV2, write_av2_log
from aydiv_cli.testing.kitti import SYNTH_TO_KITTI, write_kitti_frame
from aydiv_cli.testing.waymo import (
    SYNTH_TO_WAYMO,
    WaymoLaser,
    default_lasers,
    write_waymo_segment,
)

__all__ = [
    "SYNTH_TO_AV2",
    "SYNTH_TO_KITTI",
    "SYNTH_TO_WAYMO",
    "WaymoLaser",
    "default_lasers",
    "write_av2_log",
    "write_kitti_frame",
    "write_waymo_segment",
]
