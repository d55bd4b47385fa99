"""`aydiv train`: train the preset's detector into a run directory (resumable, multi-GPU)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from aydiv_cli import procs
from aydiv_cli.cli.common import (
    DEFAULT_CACHE_DIR,
    DeviceOpt,
    JsonOpt,
    LoaderWorkersOpt,
    OldLoaderWorkersOpt,
    RunCacheDirOpt,
    SetOpt,
    command,
)
from aydiv_cli.cli.loader_workers import loader_workers
from aydiv_cli.cli.resume_hint import resume_command
from aydiv_cli.cli.run_cache import run_cache_dir
from aydiv_cli.console import Output
from aydiv_cli.errors import UsageError
from aydiv_cli.preset import loader
from aydiv_cli.rundir import RunDir

EXAMPLE = (
    "Example: aydiv train --preset synth-tiny --out runs/tiny --set train.epochs=4; "
    "multi-GPU: torchrun --nproc_per_node 4 -m aydiv_cli train --preset waymo --out runs/w"
)

MaxMinutesOpt = Annotated[
    float | None,
    typer.Option(
        "--max-minutes",
        min=0.0,
        metavar="M",
        help="stop training (resumably) after M minutes (ablate: per row and seed, then infer "
        "and eval)",
    ),
]
ThreadsOpt = Annotated[
    int,
    typer.Option(
        "--threads",
        min=0,
        metavar="N",
        help="torch CPU threads (0: all cores, or OMP_NUM_THREADS when set)",
    ),
]
DeterministicOpt = Annotated[
    bool,
    typer.Option(
        "--deterministic",
        help="one compute thread: bit-exact CPU runs and resumes (spconv's CPU kernels are "
        "not deterministic with more)",
    ),
]


def set_threads(n: int, deterministic: bool = False) -> int:
    """Torch compute threads (`aydiv_cli.cpu`): n, all cores for 0, one if deterministic."""
    from aydiv_cli.cpu import set_threads as _set

    return _set(n, deterministic)


ResumeOpt = Annotated[
    bool,
    typer.Option(
        "--resume",
        help="continue the run in --out exactly where it stopped (its own preset)",
    ),
]


@command(resumes_gc=True)  # the engine resumes it before the first step
def train(
    preset: Annotated[
        str | None,
        typer.Option(
            "--preset",
            "-p",
            metavar="NAME|FILE",
            help="built-in preset name or YAML file (with --resume: default the run's own)",
        ),
    ] = None,
    out_dir: Annotated[
        Path | None,
        typer.Option("--out", metavar="DIR", help="run directory (default: runs/<preset name>)"),
    ] = None,
    overrides: SetOpt = None,
    resume: ResumeOpt = False,
    cache_dir: RunCacheDirOpt = None,
    device: DeviceOpt = "auto",
    workers: LoaderWorkersOpt = None,
    old_workers: OldLoaderWorkersOpt = None,
    threads: ThreadsOpt = 0,
    deterministic: DeterministicOpt = False,
    max_steps: Annotated[
        int | None,
        typer.Option(
            "--max-steps",
            min=1,
            metavar="N",
            help="stop (resumably) once N steps are done in total; the schedule is unchanged",
        ),
    ] = None,
    max_minutes: Annotated[
        float | None,
        typer.Option(
            "--max-minutes",
            min=0.0,
            metavar="M",
            help="size train.steps from a short probe so that the whole command (start-up, "
            "annealing, validation and checkpoints included) fits M minutes, and stop "
            "(resumably) at M minutes",
        ),
    ] = None,
    json_mode: JsonOpt = False,
) -> None:
    """Train a detector: checkpoints, metrics.jsonl and validation in the run directory.

    Ctrl-C (SIGTERM) finishes the current step, writes checkpoints/last.pt and exits 130
    (143); the same
    command with --resume continues exactly where it stopped. Under torchrun every process
    takes its share of each global batch (train.batch_size); rank 0 logs and saves.
    """
    from aydiv_cli.train.schedule import command_origin

    origin = command_origin()  # what --max-minutes counts from
    from aydiv_cli.train import quiet_library_warnings
    from aydiv_cli.train.engine import TrainOptions
    from aydiv_cli.train.engine import train as run_training

    quiet_library_warnings()
    if deterministic and threads > 1:
        raise UsageError(f"--deterministic runs one compute thread; drop --threads {threads}")
    set_threads(threads, deterministic)
    out = Output(json_mode)
    n_workers = loader_workers(workers, old_workers, out)
    if preset is None and not resume:
        raise UsageError("give --preset NAME|FILE (or --resume with --out of an existing run)")
    if preset is None:
        if out_dir is None:
            raise UsageError("--resume without --preset needs --out DIR of the run")
        loaded = loader.load_run(RunDir.open(out_dir), overrides or [])
        ref = str(RunDir(out_dir).preset_file)
    else:
        loaded = loader.load(preset, overrides or [])
        ref = preset
    run_path = out_dir or Path("runs") / loaded.preset.name
    if resume and RunDir(run_path).preset_file.is_file():
        cache_dir = run_cache_dir(RunDir(run_path), cache_dir, out)
    cache_dir = cache_dir if cache_dir is not None else DEFAULT_CACHE_DIR
    again = resume_command(preset, run_path, cache_dir, overrides or [])
    opts = TrainOptions(
        out=run_path,
        cache_dir=cache_dir,
        resume=resume,
        device=device,
        workers=n_workers,
        max_steps=max_steps,
        max_minutes=max_minutes,
        budget_origin=origin,
        json_mode=json_mode,
        preset_ref=ref,
    )
    if max_minutes is not None and not resume:
        from aydiv_cli.train.schedule import size_to_budget

        loaded, opts.budget_probe = size_to_budget(loaded, opts, out, max_minutes)
    summary = run_training(loaded, opts, out)
    if summary.rank != 0:
        if summary.stopped == "interrupted":
            raise typer.Exit(procs.exit_code())
        return
    out.show(_table(summary))
    if summary.stopped == "interrupted":
        out.info(
            f"interrupted at step {summary.global_step}: wrote {summary.last_checkpoint}; "
            f"continue with: {again}"
        )
    elif summary.stopped in ("max_steps", "budget"):
        out.info(
            f"stopped ({summary.stopped.replace('_', ' ')}) at step {summary.global_step} of "
            f"{summary.total_steps}; continue with: {again}"
        )
    out.result(summary.as_dict())
    if summary.stopped == "interrupted":
        raise typer.Exit(procs.exit_code())


def _table(s) -> Table:
    t = Table(title=f"aydiv train: {s.preset} -> {s.run}")
    for col in ("epochs", "steps", "frames/s", "skipped", "best", "stopped", "seconds"):
        t.add_column(col, justify="left" if col in ("best", "stopped") else "right")
    best = f"{s.best['name']} {s.best['value']:.4f} (epoch {s.best['epoch']})" if s.best else "-"
    t.add_row(
        f"{s.epoch}/{s.epochs}",
        f"{s.global_step}/{s.total_steps}",
        f"{s.frames_per_s:.2f}",
        str(s.skipped_steps),
        best,
        s.stopped,
        f"{s.seconds:.1f}",
    )
    return t
