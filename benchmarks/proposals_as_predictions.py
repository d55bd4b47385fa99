"""Diagnostic: `aydiv infer` that writes the RPN's proposals (boxes, RPN score, RPN class)
as the predictions, skipping the RoI head, so that `aydiv eval --breakdown` tells what the
first stage finds (its misses) apart from what the second stage loses.

    python benchmarks/proposals_as_predictions.py infer --run runs/tiny --out props.parquet
    aydiv eval --pred props.parquet --run runs/tiny --breakdown
"""

from __future__ import annotations

import sys

import torch

from aydiv_cli.model import roi_head


@torch.no_grad()
def proposals_as_detections(self, cls, reg, proposals, direction=None):
    out = []
    for i in range(proposals["rois"].shape[0]):  # a loop over the frames of the batch
        v = proposals["valid"][i]
        out.append(
            {
                "boxes": proposals["rois"][i][v],
                "labels": proposals["labels"][i][v],
                "scores": proposals["scores"][i][v],
            }
        )
    return out


if __name__ == "__main__":
    roi_head.RoIHead.postprocess = proposals_as_detections
    from aydiv_cli.__main__ import main

    sys.argv = ["aydiv", *sys.argv[1:]]
    main()
