"""Metric cores: Waymo AP/APH (`waymo`), Argoverse 2 (`av2`), KITTI (`kitti`), matching the
official evaluators; ground truth from the frame cache (`groundtruth`), PR pictures (`plots`).

The `metric` stages (`stages/metrics/`) adapt these cores to the stage contract
(`aydiv_cli.contracts.metric`); `aydiv_cli.evaluate` runs the preset's metric.
"""
