"""`aydiv ablate`: a matrix of preset overrides -> train / infer / eval per row -> one table.

    matrix, path = load_matrix("paper")                      # ablate.matrix
    plan = build_plan("synth", matrix, path, Path("runs/abl"), seeds=2)   # ablate.plan
    doc = Ablation(plan, AblateOptions(cache_dir=...), Output()).run()    # ablate.runner

Layout of the output directory:

    <out>/ablation.md  ablation.csv  ablation.json  ablation.png      (ablate.report)
    <out>/<row>/seed-<seed>/      a run directory (aydiv train / infer / eval) + ablate.json
    <out>/_depth/seed-<s>-<key>/  a learned depth network (aydiv depth train), if a row needs one
"""

from aydiv_cli.ablate.matrix import Matrix, load_matrix
from aydiv_cli.ablate.plan import Plan, RunSpec, build_plan
from aydiv_cli.ablate.runner import AblateOptions, Ablation, Interrupted

__all__ = [
    "AblateOptions",
    "Ablation",
    "Interrupted",
    "Matrix",
    "Plan",
    "RunSpec",
    "build_plan",
    "load_matrix",
]
