"""CPU resources of a run: compute threads and DataLoader workers.

- Compute threads (`--threads N`): N torch intra-op threads; 0 (the default) means every
  core this process may use (its CPU affinity), or `OMP_NUM_THREADS` when that is set.
- `--deterministic`: one compute thread. spconv's CPU kernels accumulate in a
  thread-dependent order, so only one thread gives bit-exact runs and resumes.
- DataLoader workers (`--workers`, default `auto`): one per eight cores, at least one and at
  most four. Each worker reads and augments frames on one torch thread (about a fifth of a
  step's work on synth-tiny), so the workers prefetch without taking the compute threads'
  cores away, and none is started for in-process loading (`--workers 0`).
"""

from __future__ import annotations

import os

AUTO = -1  # the `--workers auto` value


def usable_cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def compute_threads(requested: int, deterministic: bool = False) -> int:
    """Threads for `--threads requested` (0: all usable cores, or OMP_NUM_THREADS)."""
    if deterministic:
        return 1
    if requested > 0:
        return requested
    env = os.environ.get("OMP_NUM_THREADS", "")
    return int(env) if env.isdigit() and int(env) > 0 else usable_cores()


def loader_workers(requested: int | None) -> int:
    """DataLoader processes for `--workers requested` (None or AUTO: sized to the cores)."""
    if requested is None or requested == AUTO:
        return min(4, max(1, usable_cores() // 8))
    return int(requested)


def set_threads(requested: int, deterministic: bool = False) -> int:
    """Set torch's compute threads for this process; returns how many."""
    import torch

    n = compute_threads(requested, deterministic)
    if torch.get_num_threads() != n:
        torch.set_num_threads(n)
    return n
