"""A generated (synthetic) split is reused only for the source config that generated it:
another config is one line naming the differing keys, never a silent run on the old frames."""

from __future__ import annotations

import pytest

from aydiv_cli.console import Output
from aydiv_cli.convert import ensure_split
from aydiv_cli.errors import DataError
from aydiv_cli.preset import loader

SMALL = ["source.config.frames.train=4", "source.config.frames.val=2"]


def test_same_config_reuses_and_another_config_names_the_keys(tmp_path):
    cache = ensure_split(loader.load("synth-tiny", SMALL), tmp_path, "val", Output(True))
    assert len(cache) == 2
    again = ensure_split(loader.load("synth-tiny", SMALL), tmp_path, "val", Output(True))
    assert len(again) == 2

    other = loader.load("synth-tiny", [*SMALL, "source.config.frames.val=3"])
    with pytest.raises(DataError) as err:
        ensure_split(other, tmp_path, "val", Output(True))
    msg = str(err.value)
    assert "source.config.frames.val differs" in msg and "dataset.name" in msg
    assert "\n" not in msg

    # under another dataset name the new config gets its own split, the old one stays
    renamed = loader.load("synth-tiny", [*SMALL, "source.config.frames.val=3", "dataset.name=t3"])
    assert len(ensure_split(renamed, tmp_path, "val", Output(True))) == 3
    assert len(ensure_split(loader.load("synth-tiny", SMALL), tmp_path, "val", Output(True))) == 2
