"""A run directory: everything one training run produced, readable by later steps.

runs/NAME/
  preset.yaml            the resolved preset (every default filled in) that trained it
  run.json               command line, working directory, environment (`aydiv doctor`) and
                         the frame cache directory it trained on (`cache_dir`)
  metrics.jsonl          one JSON line per logged step / epoch (train)
  checkpoints/           epoch-NNNN.pt, last.pt, best.pt (train; atomic writes)
  predictions/<split>.parquet   (infer)
  metrics.json           (eval), metrics-<split>.json for other splits
  viz/                   pictures (infer --viz, eval --plots)
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import yaml

from aydiv_cli.atomic import write_text
from aydiv_cli.errors import DataError

#: yaml's safe loader and dumper in C (libyaml) when PyYAML has them: the same documents and
#: text, ~8x faster (a preset and its base cost `aydiv train` ~25 ms of start-up in Python)
SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
SAFE_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


@dataclass(frozen=True)
class RunDir:
    path: Path

    @classmethod
    def open(cls, path: str | os.PathLike) -> RunDir:
        """An existing run directory (must hold preset.yaml)."""
        run = cls(Path(path))
        if not run.preset_file.is_file():
            raise DataError(f"{run.path}: not an aydiv run directory (no preset.yaml)")
        return run

    @property
    def preset_file(self) -> Path:
        return self.path / "preset.yaml"

    @property
    def log_file(self) -> Path:
        return self.path / "metrics.jsonl"

    @property
    def checkpoints(self) -> Path:
        return self.path / "checkpoints"

    @property
    def last_checkpoint(self) -> Path:
        return self.checkpoints / "last.pt"

    @property
    def best_checkpoint(self) -> Path:
        return self.checkpoints / "best.pt"

    @property
    def record_file(self) -> Path:
        return self.path / "run.json"

    def recorded_cache_dir(self) -> Path | None:
        """The frame cache directory run.json records (None: not recorded, an older run)."""
        if not self.record_file.is_file():
            return None
        try:
            record = json.loads(self.record_file.read_text())
        except (OSError, ValueError) as e:  # ValueError: not JSON, not UTF-8
            raise DataError(f"{self.record_file}: unreadable ({e})") from None
        value = record.get("cache_dir") if isinstance(record, dict) else None
        if value is None:
            return None
        if not isinstance(value, str) or not value:
            raise DataError(f"{self.record_file}: field cache_dir is not a path: {value!r}")
        return Path(value)

    def predictions(self, split: str) -> Path:
        return self.path / "predictions" / f"{split}.parquet"

    def metrics_file(self, split: str = "val") -> Path:
        return self.path / ("metrics.json" if split == "val" else f"metrics-{split}.json")

    @property
    def viz(self) -> Path:
        return self.path / "viz"

    def write_preset(self, loaded) -> None:
        """preset.yaml: a `LoadedPreset`'s resolved document, headed by its hash."""
        text = f"# resolved preset, hash {loaded.hash}\n" + yaml.dump(
            loaded.resolved, Dumper=SAFE_DUMPER, sort_keys=False
        )
        write_text(self.preset_file, text)

    def read_preset(self) -> dict:
        """preset.yaml as written (unvalidated: `preset.loader.load_run` validates it)."""
        try:
            data = yaml.load(self.preset_file.read_text(), Loader=SAFE_LOADER)
        except (OSError, ValueError, yaml.YAMLError) as e:  # ValueError: not UTF-8
            raise DataError(f"{self.preset_file}: unreadable ({e})") from None
        if not isinstance(data, dict):
            raise DataError(f"{self.preset_file}: not a preset (not a YAML mapping)")
        return data
