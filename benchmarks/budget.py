"""How many epochs of a one-cycle schedule a fixed training budget buys (shared by the
learning benchmarks).

The schedule is sized in whole epochs (`train.epochs`), the nearest number to what the
budget allows at the probed speed (at least one); training then runs under `--max-minutes
budget`, so a schedule a little longer than the budget is cut in its final, low-lr part
rather than a budget of 1.9 epochs buying only one.
"""

from __future__ import annotations


def fit_epochs(budget_min: float, s_per_step: float, steps_per_epoch: int) -> int:
    epoch_s = max(s_per_step * steps_per_epoch, 1e-9)
    return max(1, round(60.0 * budget_min / epoch_s))
