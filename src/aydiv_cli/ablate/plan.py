"""From a matrix to runs: every (row, seed) with its overrides, preset, run directory, state.

The overrides of a run, in order (later wins): the global `--set`s, the row's own (each stage
switch followed by the settings it keeps, see `Matrix.keep_shared_config`), `train.seed=base+k`
for seed k, and for a row with `learned` depth and no checkpoint of its own, the seed's
depth checkpoint (`depth.train.seed=base+k` too) trained inside the ablation directory.

Everything that can be checked without training is checked here, for every row, before any
row trains: the overrides (against the preset's models), the stage combination (the
detector is built once per row), a learned-depth checkpoint the row names, a frame cache a
real dataset needs, and run directories that hold a run of another preset. All problems
come back together as one UsageError (exit 2), each line naming its row and key. Missing
frame caches of a real dataset are listed in `Plan.missing_data` (a DataError, exit 1, when
the plan is run).
"""

from __future__ import annotations

import copy
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from aydiv_cli import registry
from aydiv_cli.ablate.matrix import Matrix
from aydiv_cli.config.stage_spec import stage_fields, stage_values
from aydiv_cli.errors import AydivError, DataError, UsageError
from aydiv_cli.preset import loader
from aydiv_cli.preset.loader import LoadedPreset, PresetError
from aydiv_cli.preset.schema import Preset
from aydiv_cli.rundir import RunDir

#: the per-run record ablate keeps beside the run's own files (train summary, overrides)
RECORD = "ablate.json"
DEPTH_DIR = "_depth"


@dataclass
class DepthJob:
    """A learned depth network the ablation trains (one per depth config and seed)."""

    key: str
    dir: Path
    loaded: LoadedPreset  # the preset whose depth.train section trains it

    @property
    def checkpoint(self) -> Path:
        return RunDir(self.dir).last_checkpoint


@dataclass
class RunSpec:
    """One row at one seed."""

    row: str
    seed_index: int
    seed: int
    overrides: list[str]  # everything applied to the preset, global ones first
    row_overrides: list[str]  # the row's part of `overrides` (with kept settings, seed, depth)
    loaded: LoadedPreset
    run_dir: Path
    components: dict[str, str]  # image_backbone, depth, fusion, roi_fusion
    depth: DepthJob | None = None
    shared_with: RunSpec | None = None  # an earlier run with the very same resolved preset

    @property
    def hash(self) -> str:
        return self.loaded.hash

    @property
    def label(self) -> str:
        return f"{self.row} seed {self.seed}"

    def state(self) -> str:
        """done | resume | new | stale (from what the run directory holds)."""
        run = RunDir(self.run_dir)
        stored = _stored_hash(run)
        if stored is not None and stored != self.hash:
            return "stale"
        if metrics_hash(run, self.loaded.preset.eval.split) == self.hash:
            return "done"
        if run.last_checkpoint.is_file() or (self.run_dir / RECORD).is_file():
            return "resume"
        return "new"


@dataclass
class Plan:
    preset_ref: str
    matrix: Matrix
    matrix_path: Path
    out: Path
    global_overrides: list[str]
    seeds: int
    selected: list[str]  # rows to run now (--only), in matrix order
    runs: list[RunSpec] = field(default_factory=list)
    missing_data: list[str] = field(default_factory=list)  # frame caches a real dataset lacks

    @property
    def reference(self) -> str:
        return self.matrix.reference_row

    def runs_of(self, row: str) -> list[RunSpec]:
        return [r for r in self.runs if r.row == row]

    def depth_jobs(self) -> list[DepthJob]:
        jobs: dict[str, DepthJob] = {}
        for r in self.runs:
            if r.depth is not None:
                jobs.setdefault(r.depth.key, r.depth)
        return list(jobs.values())


def metrics_hash(run: RunDir, split: str) -> str | None:
    """The preset hash recorded in a run's metrics file of `split` (the preset's eval split;
    None when absent or unreadable)."""
    try:
        doc = json.loads(run.metrics_file(split).read_text())
        return doc["inputs"]["preset_hash"]
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _stored_hash(run: RunDir) -> str | None:
    if not run.preset_file.is_file():
        return None
    try:
        return loader.load_run(run).hash
    except AydivError:
        return "unreadable"


def _spec_at(preset: Preset, loc: tuple) -> Any:
    for where, _, spec in stage_values(preset):
        if where == loc:
            return spec
    return None


def _stage_locations() -> dict[tuple, str]:
    return dict(stage_fields(Preset))


def _kept_settings(
    data: dict, text: str, row_texts: list[str], locations: dict[tuple, str]
) -> list[str]:
    """Overrides keeping the shared settings when `text` switches a stage to another name.

    Values of the current stage's (validated) config that the new stage's config also has
    are carried, except those the row sets itself and those equal to the new stage's
    default. Nothing is carried when the preset is not valid at this point (the row's
    validation then reports why)."""
    path, value = loader.parse_override(text)
    loc = tuple(path[:-1])
    if path[-1] != "name" or loc not in locations or not isinstance(value, str):
        return []
    kind = locations[loc]
    try:
        current = _spec_at(loader.validate(copy.deepcopy(data)), loc)
        new_cls = registry.get(kind, value)
    except AydivError:
        return []
    if current is None or current.name == value:
        return []
    old = current.config.model_dump(mode="json") if current.config is not None else {}
    try:
        defaults = new_cls.Config().model_dump(mode="json")
    except Exception:  # a stage whose config has required fields: carry every shared value
        defaults = {}
    prefix = ".".join(loc) + ".config."
    own = {t.partition("=")[0].strip() for t in row_texts}
    kept = []
    for k in new_cls.Config.model_fields:
        if k in old and prefix + k not in own and (k not in defaults or defaults[k] != old[k]):
            kept.append(f"{prefix}{k}={json.dumps(old[k])}")
    return kept


def _apply(data: dict, texts: list[str], row: str, problems: list[str]) -> bool:
    ok = True
    for text in texts:
        try:
            loader.apply_override(data, text)
        except UsageError as e:
            problems.append(f"row {row}: {e}")
            ok = False
    return ok


def _validate(data: dict, row: str, problems: list[str]) -> LoadedPreset | None:
    try:
        preset = loader.validate(copy.deepcopy(data), f"row {row}")
    except PresetError as e:
        problems.extend(str(e).splitlines())
        return None
    resolved = loader.resolved_dict(preset)
    return LoadedPreset(preset, resolved, loader.preset_hash(resolved))


def _components(loaded: LoadedPreset, uses_depth: bool) -> dict[str, str]:
    m = loaded.preset.model
    return {
        "image_backbone": m.image_backbone.name,
        "depth": loaded.preset.depth.method.name if uses_depth else "-",
        "fusion": m.fusion.name,
        "roi_fusion": m.roi_fusion.name,
    }


def _depth_key(loaded: LoadedPreset) -> str:
    """What decides a learned depth network: the data and `depth.train` (less the settings a
    resumed depth run may change, such as its step count)."""
    from aydiv_cli.depth.train import RESUMABLE_CHANGES

    r = loaded.resolved
    train = {k: v for k, v in r["depth"]["train"].items() if k not in RESUMABLE_CHANGES}
    blob = json.dumps(
        {"dataset": r["dataset"], "source": r["source"], "train": train}, sort_keys=True
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:8]


def _check_cache(loaded: LoadedPreset, cache_dir: Path, problems: list[str], seen: set) -> None:
    from aydiv_cli import evaluate as M
    from aydiv_cli.cache import FrameCache, split_dir

    p = loaded.preset
    if not p.source.stage_class("source").needs_source_dir:
        return  # generated on first use
    for split in (p.dataset.splits.train, M.resolve_split(loaded)):
        path = split_dir(cache_dir, p.dataset.name, split)
        if path in seen:
            continue
        seen.add(path)
        try:
            FrameCache(path)
        except DataError:
            problems.append(
                f"{path}: no complete frame cache for split {split!r}; create it with: aydiv "
                f"convert --preset {p.name} --split {split} --source-dir DIR "
                f"--cache-dir {cache_dir}"
            )


def build_plan(
    preset_ref: str,
    matrix: Matrix,
    matrix_path: Path,
    out: Path,
    only: list[str] | None = None,
    seeds: int = 1,
    global_overrides: list[str] | None = None,
    cache_dir: Path | None = None,
) -> Plan:
    """Resolve and check every run of the matrix (all rows, so reports can show every row
    already done); `only` selects the rows to run now. UsageError lists every problem."""
    from aydiv_cli.model.batch import image_needs
    from aydiv_cli.model.build import check_composition

    global_overrides = list(global_overrides or [])
    rows = list(matrix.rows)
    unknown = [r for r in only or [] if r not in matrix.rows]
    if unknown:
        raise UsageError(
            "\n".join(
                f"--only {r}: no such row in {matrix_path} (rows: {', '.join(rows)})"
                for r in unknown
            )
        )
    selected = [r for r in rows if not only or r in only]
    plan = Plan(preset_ref, matrix, matrix_path, out, global_overrides, seeds, selected)
    base = loader.load_raw(preset_ref)
    problems: list[str] = []
    for text in global_overrides:
        try:
            loader.apply_override(base, text)
        except UsageError as e:
            problems.append(str(e))
    if problems:
        raise UsageError("\n".join(problems))
    try:
        loader.validate(copy.deepcopy(base), f"preset {preset_ref} with the global --set")
    except PresetError as e:
        raise UsageError(str(e)) from None

    locations = _stage_locations()
    by_hash: dict[str, RunSpec] = {}
    caches_seen: set = set()
    depth_root = out.resolve() / DEPTH_DIR
    for row in rows:
        data = copy.deepcopy(base)
        row_texts: list[str] = []
        ok = True
        for text in matrix.rows[row]:
            kept = _kept_settings(data, text, matrix.rows[row], locations) if (
                matrix.keep_shared_config
            ) else []  # fmt: skip
            ok &= _apply(data, [text, *kept], row, problems)
            row_texts += [text, *kept]
        if not ok:
            continue
        loaded = _validate(data, row, problems)
        if loaded is None:
            continue
        if loaded.preset.model is None:
            problems.append(f"row {row}: preset {loaded.preset.name} has no model section")
            continue
        try:
            check_composition(loaded.preset.model, loaded.preset.dataset.classes)
        except UsageError as e:
            problems.extend(f"row {row}: {line}" for line in str(e).splitlines())
            continue
        uses_depth = image_needs(loaded.preset.model)[1]
        components = _components(loaded, uses_depth)
        method = loaded.preset.depth.method
        needs_depth = uses_depth and method.stage_class("depth").needs_training
        own_ckpt = getattr(method.config, "checkpoint", None) if needs_depth else None
        if own_ckpt is not None and not Path(own_ckpt).is_file():
            problems.append(f"row {row}: depth.method.config.checkpoint: {own_ckpt} does not exist")
            continue
        if cache_dir is not None:
            _check_cache(loaded, cache_dir, plan.missing_data, caches_seen)
        base_seed = loaded.preset.train.seed
        base_depth_seed = loaded.preset.depth.train.seed
        for k in range(seeds):
            texts = [*row_texts, f"train.seed={base_seed + k}"]
            job = None
            if needs_depth and own_ckpt is None:
                texts.append(f"depth.train.seed={base_depth_seed + k}")
                seeded = copy.deepcopy(data)
                _apply(seeded, texts[len(row_texts) :], row, problems)
                pre = _validate(seeded, row, problems)
                if pre is None:
                    continue
                key = _depth_key(pre)
                ddir = depth_root / f"seed-{base_depth_seed + k}-{key}"
                ckpt = json.dumps(str(RunDir(ddir).last_checkpoint))
                texts.append(f"depth.method.config.checkpoint={ckpt}")
            run_data = copy.deepcopy(data)
            if not _apply(run_data, texts[len(row_texts) :], row, problems):
                continue
            run_loaded = _validate(run_data, row, problems)
            if run_loaded is None:
                continue
            if needs_depth and own_ckpt is None:
                job = DepthJob(key, ddir, run_loaded)
            seed = base_seed + k
            spec = RunSpec(
                row, k, seed, [*global_overrides, *texts], texts, run_loaded,
                out / row / f"seed-{seed}", components, job,
            )  # fmt: skip
            first = by_hash.get(run_loaded.hash)
            if first is not None:
                spec.shared_with = first
                spec.run_dir = first.run_dir
            else:
                by_hash[run_loaded.hash] = spec
                if spec.state() == "stale":
                    run = RunDir(spec.run_dir)
                    keys = loader.differing_keys(loader.load_run(run).resolved, run_loaded.resolved)
                    problems.append(
                        f"row {row}: {spec.run_dir} holds a run of another preset (differs in "
                        f"{', '.join(keys[:5]) or 'its hash'}); use another --out or remove "
                        "that directory"
                    )
            plan.runs.append(spec)
    if problems:
        raise UsageError("\n".join(problems))
    return plan
