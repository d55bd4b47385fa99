"""The Parquet frame cache: schema, shards, manifest, reading (docs/ARCHITECTURE.md)."""

from aydiv_cli.cache.manifest import Manifest, locked_manifest, shard_file
from aydiv_cli.cache.reader import FrameCache, open_split, split_dir
from aydiv_cli.cache.schema import SCHEMA_VERSION, frame_schema
from aydiv_cli.cache.writer import write_shard

__all__ = [
    "SCHEMA_VERSION",
    "FrameCache",
    "Manifest",
    "frame_schema",
    "locked_manifest",
    "open_split",
    "shard_file",
    "split_dir",
    "write_shard",
]
