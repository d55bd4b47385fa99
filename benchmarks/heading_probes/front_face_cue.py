"""The LiDAR heading cue per labelled box of synth-tiny (16 val + 16 train frames): facing the
sensor or not, whether any point returns above 0.85 (the retro-reflective front face), and
per vehicle its points on the +x / -x end faces.

    python benchmarks/heading_probes/front_face_cue.py
"""

import numpy as np
import torch

from aydiv_cli.geometry.boxes import points_in_boxes, points_to_box_frame
from aydiv_cli.preset import loader

loaded = loader.load("synth-tiny", ["source.config.frames.train=64", "source.config.frames.val=16"])
src = loaded.preset.source.create("source")
fr = list(src.frames("val", "00000", limit=16)) + list(src.frames("train", "00000", limit=16))
rows = []
for f in fr:
    b = torch.tensor(f.boxes.params)
    p = torch.tensor(f.points)
    lab = np.asarray(f.boxes.label)
    m = points_in_boxes(p, b)
    for i in range(len(b)):
        pts = p[m[i]]
        if len(pts) < 5:
            continue
        loc = points_to_box_frame(pts, b[i : i + 1])[0]
        bear = np.arctan2(-b[i, 1], -b[i, 0])
        toward = np.cos(b[i, 6] - bear) > 0
        bright = pts[:, 3] > 0.85
        front_bright = int((bright & (loc[:, 0] > 0)).sum())
        back_bright = int((bright & (loc[:, 0] < 0)).sum())
        rows.append(
            (
                lab[i],
                bool(toward),
                int(bright.sum()),
                front_bright,
                back_bright,
                len(pts),
                float(pts[:, 3].max()),
            )
        )

for c in sorted(set(str(r[0]) for r in rows)):
    rr = [r for r in rows if str(r[0]) == c]
    tw = [r for r in rr if r[1]]
    aw = [r for r in rr if not r[1]]
    print(
        c,
        len(rr),
        "toward: bright>0",
        sum(r[2] > 0 for r in tw),
        "/",
        len(tw),
        " away: bright>0",
        sum(r[2] > 0 for r in aw),
        "/",
        len(aw),
        "back_bright",
        sum(r[4] for r in rr),
        "maxint away med",
        np.median([r[6] for r in aw]) if aw else None,
    )
print("---- per toward vehicle: n pts, n bright, n on +x end face, n on -x end face, |yaw-bear|")
for f in fr[:16]:
    b = torch.tensor(f.boxes.params)
    p = torch.tensor(f.points)
    lab = np.asarray(f.boxes.label)
    m = points_in_boxes(p, b)
    for i in range(len(b)):
        if lab[i] != "VEHICLE":
            continue
        pts = p[m[i]]
        if len(pts) < 5:
            continue
        loc = points_to_box_frame(pts, b[i : i + 1])[0]
        L = float(b[i, 3])
        bear = float(np.arctan2(-b[i, 1], -b[i, 0]))
        d = (float(b[i, 6]) - bear + np.pi) % (2 * np.pi) - np.pi
        print(
            len(pts),
            int((pts[:, 3] > 0.85).sum()),
            int((loc[:, 0] > L / 2 - 0.1).sum()),
            int((loc[:, 0] < -L / 2 + 0.1).sum()),
            f"{d:+.2f}",
            f"dist {float(b[i, :2].norm()):.1f}",
            f"imax {float(pts[:, 3].max()):.2f}",
        )
