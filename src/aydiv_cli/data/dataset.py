"""Datasets over the frame cache for training and inference, and their deterministic sampler.

Memory stays bounded: an item reads one small row group of the cache (`FrameCache[i]`) and,
with GT sampling, only the pasted objects' rows of the memory-mapped database. Both open
their files lazily per process, so the datasets go to DataLoader workers as they are.

Determinism. A training item is addressed by `(epoch, index)` and draws its augmentation
from generators seeded by `(seed, epoch, index)`; the order of an epoch is the permutation
seeded by `(seed, epoch)`, cut into global batches of which each process takes its own slice
(`EpochBatchSampler`). Which frames a step sees and how they are augmented therefore depend
on neither the number of DataLoader workers nor the number of processes, and a resumed run
simply starts the sampler at the step it stopped at.
"""

from __future__ import annotations

import os

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from aydiv_cli import procs
from aydiv_cli.cache import FrameCache
from aydiv_cli.data.augment import Augmenter, in_bev_range
from aydiv_cli.model.batch import Sample, SampleBuilder, collate


def epoch_permutation(n: int, seed: int, epoch: int) -> np.ndarray:
    return np.random.default_rng(np.random.SeedSequence([seed, epoch])).permutation(n)


class EpochBatchSampler(Sampler):
    """One epoch's batches of `(epoch, index)` for process `rank` of `world`, from `start`.

    The epoch permutation is cut into `len(dataset) // global_batch` global batches (the
    incomplete last one is dropped, so every process runs the same number of steps); process
    r takes items `[r * b, (r + 1) * b)` of each, b = global_batch / world: disjoint slices.
    """

    def __init__(self, n, global_batch, seed, epoch, rank=0, world=1, start=0):
        if global_batch % world:
            raise ValueError(f"batch {global_batch} does not divide by {world} processes")
        self.n, self.global_batch, self.seed, self.epoch = n, global_batch, seed, epoch
        self.rank, self.world, self.start = rank, world, start
        self.per_rank = global_batch // world

    @property
    def steps(self) -> int:
        return self.n // self.global_batch

    def __len__(self) -> int:
        return max(0, self.steps - self.start)

    def global_batch_indices(self, step: int) -> np.ndarray:
        perm = epoch_permutation(self.n, self.seed, self.epoch)
        return perm[step * self.global_batch : (step + 1) * self.global_batch]

    def __iter__(self):
        perm = epoch_permutation(self.n, self.seed, self.epoch)
        b, r = self.per_rank, self.rank
        for step in range(self.start, self.steps):
            g = perm[step * self.global_batch : (step + 1) * self.global_batch]
            yield [(self.epoch, int(i)) for i in g[r * b : (r + 1) * b]]


def drop_out_of_range(sample: Sample, point_range) -> Sample:
    """Drop GT boxes whose centre left the BEV point range (after augmentation)."""
    keep = in_bev_range(sample.boxes, point_range)
    if keep.all():
        return sample
    from dataclasses import replace

    return replace(sample, boxes=sample.boxes[keep], labels=sample.labels[keep])


class TrainDataset(Dataset):
    """`(epoch, index)` -> augmented `Sample` (see the module docstring)."""

    def __init__(
        self,
        cache: FrameCache,
        builder: SampleBuilder,
        augmenter: Augmenter | None,
        seed: int,
        point_range,
    ):
        self.cache, self.builder, self.augmenter = cache, builder, augmenter
        self.seed, self.point_range = int(seed), tuple(point_range)

    def __len__(self) -> int:
        return len(self.cache)

    def rngs(self, epoch: int, index: int) -> list[np.random.Generator]:
        """The generators of item (epoch, index): GT sampling, object noise, world."""
        seq = np.random.SeedSequence([self.seed, int(epoch), int(index)])
        return [np.random.default_rng(s) for s in seq.spawn(3)]

    def __getitem__(self, key) -> Sample:
        epoch, index = key
        frame = self.cache[int(index)]
        if self.augmenter is None:
            return drop_out_of_range(self.builder(frame), self.point_range)
        rngs = self.rngs(epoch, index)
        frame, _ = self.augmenter.frame(frame, rngs[:2])
        sample = self.augmenter.sample(self.builder(frame), rngs[2])
        return drop_out_of_range(sample, self.point_range)


class InferDataset(Dataset):
    """index -> (Sample without augmentation, (segment, timestamp_us))."""

    def __init__(self, cache: FrameCache, builder: SampleBuilder):
        self.cache, self.builder = cache, builder

    def __len__(self) -> int:
        return len(self.cache)

    def __getitem__(self, index: int):
        frame = self.cache[int(index)]
        return self.builder(frame), (frame.segment, frame.timestamp_us)


def collate_infer(items):
    samples = [s for s, _ in items]
    return collate(samples), [m for _, m in items]


def worker_init(_worker_id: int) -> None:
    """DataLoader workers: one thread each; Ctrl-C and SIGTERM are the main process's
    business (it writes a checkpoint and stops the workers itself), and a worker dies with
    its parent (`procs.worker_process`)."""
    procs.worker_process(os.getppid())
    torch.set_num_threads(1)
