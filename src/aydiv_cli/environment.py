"""The software and hardware a run sees: what `aydiv doctor` prints and `run.json` records.

    env = collect(cache_dir)        # plain data (JSON-ready)
    env["problems"]                 # what a run needs that is broken (doctor exits 1)
    write_run_record(run_dir)       # <run>/run.json: this environment + the command line

Checked: aydiv, Python, torch (its CUDA build, CUDA runtime / driver, cuDNN, GPUs with
memory), the CPU (threads, bfloat16 units), the spconv distribution and whether its CUDA
build fits torch's (the classic mismatch: spconv's prebuilt `spconv-cuXYZ` wheels need the
CUDA major version of torch; minor versions are compatible, CUDA's minor-version
compatibility), the cache directory with its free disk, and every registered stage (a
stage whose import raises is named; run.json counts them without importing them).
Problems (exit 1): spconv missing, failing to import, installed twice, or of another CUDA
major than torch, a CPU-only spconv while CUDA is usable, a stage that fails to import.
Warnings: no CUDA device, little free disk.
"""

from __future__ import annotations

import datetime as _dt
import importlib.metadata as md
import json
import os
import platform
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import torch

from aydiv_cli import __version__, registry

__all__ = ["collect", "recommended_spconv", "write_run_record"]

#: CUDA builds of spconv on the package index (spconv-cu<major><minor>), newest last
SPCONV_CUDA_BUILDS = ((12, 0), (12, 1), (12, 4), (12, 6))
LOW_DISK_GIB = 5.0


def _cuda_of_spconv(dist_name: str) -> tuple[int, int] | None:
    """(major, minor) of a spconv-cuXYZ distribution name, None for the CPU build `spconv`."""
    m = re.fullmatch(r"spconv-cu(\d+)(\d)", dist_name.lower())
    return (int(m.group(1)), int(m.group(2))) if m else None


def recommended_spconv(torch_cuda: str | None) -> str:
    """The spconv distribution for a torch CUDA version ("12.6" -> spconv-cu126; None -> spconv,
    the CPU build): the newest build of the same CUDA major not newer than torch's."""
    if not torch_cuda:
        return "spconv"
    major, minor = (int(v) for v in torch_cuda.split(".")[:2])
    fits = [b for b in SPCONV_CUDA_BUILDS if b[0] == major and b[1] <= minor]
    if not fits:
        return f"none for CUDA {torch_cuda} (spconv builds: CUDA 12.0-12.6; use a CUDA 12 torch)"
    return "spconv-cu{}{}".format(*fits[-1])


def _maybe_spconv(dist: md.Distribution) -> bool:
    """Whether `dist` may be a spconv build, from its dist-info folder's name when importlib
    knows it (reading every distribution's metadata cost ~25 ms of each `aydiv train`)."""
    quick = getattr(dist, "_normalized_name", None)
    return not isinstance(quick, str) or quick.lower().startswith("spconv")


def _spconv(torch_cuda: str | None, cuda_usable: bool) -> tuple[dict, list[str]]:
    dists = sorted(
        {d.metadata["Name"]: d.version for d in md.distributions()
         if _maybe_spconv(d) and (d.metadata["Name"] or "").lower().startswith("spconv")}.items()
    )  # fmt: skip
    info: dict[str, Any] = {
        "distributions": [f"{n} {v}" for n, v in dists],
        "recommended": recommended_spconv(torch_cuda),
    }
    problems = []
    if not dists:
        problems.append(f"spconv is not installed (pip install {info['recommended']})")
        info["matches_torch"] = False
        return info, problems
    if len(dists) > 1:
        problems.append(
            f"several spconv distributions are installed ({', '.join(info['distributions'])}): "
            f"they overwrite each other's files; keep one ({info['recommended']})"
        )
    name, version = dists[0]
    cuda = _cuda_of_spconv(name)
    info.update(name=name, version=version, cuda=None if cuda is None else f"{cuda[0]}.{cuda[1]}")
    if cuda is None:
        match = not cuda_usable  # the CPU build cannot run on CUDA tensors
        why = "the CPU build of spconv cannot run sparse convolutions on the GPU"
    elif torch_cuda is None:
        match, why = True, ""  # a CUDA spconv runs its CPU kernels with a CPU torch too
    else:
        match = cuda[0] == int(torch_cuda.split(".")[0])
        why = f"spconv is built for CUDA {info['cuda']}, torch for CUDA {torch_cuda}"
    info["matches_torch"] = match
    if not match:
        problems.append(f"spconv/torch CUDA mismatch: {why}; install {info['recommended']}")
    try:
        import aydiv_cli.model.spconv_backend  # noqa: F401
    except Exception as e:  # an ABI mismatch shows up as any kind of import error
        problems.append(f"spconv ({name} {version}) fails to import: {type(e).__name__}: {e}")
        info["imports"] = False
    else:
        info["imports"] = True
    return info, problems


def _driver_version() -> str | None:
    exe = shutil.which("nvidia-smi")
    if exe is None:
        return None
    try:
        out = subprocess.run(
            [exe, "--query-gpu=driver_version", "--format=csv,noheader"],
            capture_output=True, text=True, timeout=20,
        )  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    lines = out.stdout.strip().splitlines()
    return lines[0].strip() if out.returncode == 0 and lines else None


def _cuda() -> dict:
    usable = torch.cuda.is_available()
    info: dict[str, Any] = {
        "torch_cuda_build": torch.version.cuda,
        "available": usable,
        "runtime": None,
        "driver": _driver_version(),
        "cudnn": None,
        "gpus": [],
    }
    if usable:
        info["runtime"] = torch.version.cuda
        info["cudnn"] = torch.backends.cudnn.version()
        for i in range(torch.cuda.device_count()):
            p = torch.cuda.get_device_properties(i)
            info["gpus"].append({
                "index": i, "name": p.name, "memory_gib": round(p.total_memory / 2**30, 2),
                "capability": f"{p.major}.{p.minor}", "multiprocessors": p.multi_processor_count,
            })  # fmt: skip
    return info


def _cpu() -> dict:
    probe = getattr(torch.cpu, "_is_avx512_bf16_supported", None)
    amx = getattr(torch.cpu, "_is_amx_tile_supported", None)
    return {
        "machine": platform.machine(),
        "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "torch_interop_threads": torch.get_num_interop_threads(),
        "bf16_units": {
            "avx512_bf16": bool(probe()) if probe else None,
            "amx": bool(amx()) if amx else None,
        },
    }


def _cache(cache_dir: Path | None) -> dict:
    if cache_dir is None:
        return {}
    path = Path(cache_dir).absolute()
    probe = path
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    usage = shutil.disk_usage(probe)
    return {"path": str(path), "exists": path.is_dir(), "free_gib": round(usage.free / 2**30, 2)}


def _stages(import_them: bool) -> tuple[dict, list[str]]:
    entries = registry.entries()
    if not import_them:
        return {"registered": len(entries), "imports_checked": False}, []
    broken = []
    for entry in entries:
        try:
            entry.load()
        except registry.AydivError as e:
            broken.append({"kind": entry.kind, "name": entry.name, "origin": entry.origin,
                           "error": str(e)})  # fmt: skip
    return {"registered": len(entries), "broken": broken}, [b["error"] for b in broken]


def collect(cache_dir: Path | None = None, import_stages: bool = True) -> dict[str, Any]:
    """Everything `aydiv doctor` reports, as plain data; `problems` lists what is broken.

    `import_stages=False` (run.json) counts the registered stages without importing each
    one: a run imports the stages its preset names while validating it, and importing the
    others cost `aydiv train` ~0.15 CPU s before its first step (`aydiv doctor` checks them)."""
    cuda = _cuda()
    spconv, problems = _spconv(torch.version.cuda, cuda["available"])
    stages, broken = _stages(import_stages)
    warnings = []
    if not cuda["available"]:
        built = torch.version.cuda
        warnings.append(
            "no CUDA device: runs use the CPU"
            + (f" (torch is built for CUDA {built})" if built else " (torch is a CPU build)")
        )
    cache = _cache(cache_dir)
    if cache and cache["free_gib"] < LOW_DISK_GIB:
        warnings.append(f"{cache['path']}: only {cache['free_gib']} GiB free")
    return {
        "aydiv": __version__,
        "python": {"version": platform.python_version(), "executable": sys.executable},
        "platform": platform.platform(),
        "torch": {"version": torch.__version__, "cuda_build": torch.version.cuda},
        "cuda": cuda,
        "cpu": _cpu(),
        "spconv": spconv,
        "cache": cache,
        "stages": stages,
        "problems": problems + broken,
        "warnings": warnings,
    }


def write_run_record(
    run_dir: Path, argv: list[str] | None = None, cache_dir: Path | None = None
) -> Path:
    """Write `<run_dir>/run.json`: the command line, working directory, time and `collect()`.
    A resumed run keeps its first record and appends the new command to `resumed`.
    `cache_dir` (absolute) is what later `infer/eval --run` read the frames from: the
    top-level key holds the latest training call's."""
    from aydiv_cli.atomic import write_text

    argv = list(sys.argv if argv is None else argv)
    now = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    call = {"argv": argv, "command": shlex.join(argv), "cwd": os.getcwd(), "time": now}
    if cache_dir is not None:
        call["cache_dir"] = str(Path(cache_dir).resolve())
    path = Path(run_dir) / "run.json"
    record = None
    if path.is_file():
        try:
            record = json.loads(path.read_text())
        except (OSError, ValueError):
            record = None
    if isinstance(record, dict) and "command" in record:
        record.setdefault("resumed", []).append({**call, "aydiv": __version__,
                                                 "torch": torch.__version__})  # fmt: skip
        if "cache_dir" in call:
            record["cache_dir"] = call["cache_dir"]
    else:
        record = {**call, "environment": collect(import_stages=False)}
    write_text(path, json.dumps(record, indent=2) + "\n")
    return path
