"""Synthetic frames shaped for each dataset's writer: camera rigs named as the dataset names
them, and a small world for fast tests (a 32-beam LiDAR, 30 m)."""

from __future__ import annotations

from aydiv_cli.frames import Frame
from aydiv_cli.synth import SynthConfig, SynthWorld

SMALL_LIDAR = {"beams": 32, "azimuth_steps": 512, "max_range": 35.0}
SMALL_WORLD = {"range_m": 30.0}


def kitti_cameras(width: int = 621, height: int = 188) -> list[dict]:
    """image_2 at KITTI's mount (0.27 m ahead of the LiDAR, 1.65 m high, 81 deg wide)."""
    return [
        dict(name="image_2", width=width, height=height, hfov_deg=81.0, position=(0.27, 0.0, 1.65))
    ]


def av2_cameras(width: int = 200, height: int = 150) -> list[dict]:
    """The 7 ring cameras (in av2's order); ring_front_center portrait as in AV2."""
    yaws = {
        "ring_front_center": 0.0,
        "ring_front_left": 45.0,
        "ring_front_right": -45.0,
        "ring_rear_left": 153.0,
        "ring_rear_right": -153.0,
        "ring_side_left": 100.0,
        "ring_side_right": -100.0,
    }
    return [
        dict(
            name=name,
            width=height if name == "ring_front_center" else width,
            height=width if name == "ring_front_center" else height,
            hfov_deg=50.0 if name == "ring_front_center" else 62.0,
            position=(1.6, 0.0, 1.4),
            yaw_deg=yaw,
        )
        for name, yaw in yaws.items()
    ]


def waymo_cameras(width: int = 240, height: int = 160) -> list[dict]:
    """The 5 cameras (SIDE_* shorter, as in Waymo)."""
    yaws = {"FRONT": 0.0, "FRONT_LEFT": 45.0, "FRONT_RIGHT": -45.0, "SIDE_LEFT": 90.0}
    yaws["SIDE_RIGHT"] = -90.0
    return [
        dict(
            name=name,
            width=width,
            height=height if "SIDE" not in name else int(height * 0.69),
            hfov_deg=50.0,
            position=(1.5, 0.0, 2.1),
            yaw_deg=yaw,
        )
        for name, yaw in yaws.items()
    ]


def synth_frames(
    n: int,
    cameras: list[dict],
    seed: int = 0,
    split: str = "native",
    lidar: dict | None = None,
    world: dict | None = None,
) -> list[Frame]:
    """`n` frames of the synthetic world (small LiDAR and world unless given)."""
    cfg = SynthConfig(
        seed=seed,
        cameras=cameras,
        lidar=SMALL_LIDAR if lidar is None else lidar,
        world=SMALL_WORLD if world is None else world,
    )
    world_ = SynthWorld(cfg)
    return [world_.frame(split, i, f"{split}-{i}", i) for i in range(n)]
