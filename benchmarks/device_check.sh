#!/usr/bin/env bash
# The GPU check of aydiv, for a machine with an NVIDIA GPU (sized for under 8 minutes on one
# H100-class GPU; written without one, not yet run on a GPU):
#
#   1. installs the CUDA build of torch and the spconv-cu12x wheel that matches it
#      (`aydiv doctor` names it), aydiv itself with its test extras;
#   2. runs `aydiv doctor` (stops when something a run needs is broken);
#   3. runs the tests marked `cuda` (geometry, voxelisation, spconv, the detector under
#      float16 autocast, DDP on NCCL with 2+ GPUs);
#   4. trains the synth preset for 200 steps with mixed precision, infers and evaluates;
#   5. times inference at batch 1 for the synth and the waymo presets' models (a Waymo-size
#      frame: five cameras, ~150 k points) and one waymo training step at its per-GPU batch;
#   6. prints one JSON line per figure (and writes them to $OUT/device_check.jsonl).
#
# stdout holds the JSON lines only; everything else goes to stderr.
#
# Usage (from the repository root):
#   bash benchmarks/device_check.sh [OUT_DIR]            # default OUT_DIR: device-check
# Environment:
#   PYTHON=python3        interpreter (a venv of it is NOT made: use one you own)
#   TORCH_SPEC=torch      what to pip-install for torch (e.g. "torch==2.13.0")
#   TORCH_INDEX_URL=...   pip index of a CUDA build of torch (e.g. a CUDA 12.6 one: spconv
#                         has CUDA 12 builds only)
#   WHEELS=DIR            install offline from a folder of wheels (pip --no-index)
#   NO_INSTALL=1          use what is installed (torch, spconv-cu12x, aydiv)
#   STEPS=200 WORKERS=8   training steps, DataLoader / conversion workers
#   DEVICE=cuda PRESET=synth SKIP_WAYMO=   a dry run of the rest on a CPU:
#     NO_INSTALL=1 DEVICE=cpu PRESET=synth-tiny STEPS=4 WORKERS=1 SKIP_WAYMO=1 bash ...
set -euo pipefail

OUT=${1:-device-check}
PY=${PYTHON:-python3}
STEPS=${STEPS:-200}
WORKERS=${WORKERS:-8}
DEVICE=${DEVICE:-cuda}
PRESET=${PRESET:-synth}
CACHE="$OUT/cache"
RUN="$OUT/run-$PRESET"
mkdir -p "$OUT"
LINES="$OUT/device_check.jsonl"
: >"$LINES"
export PYTHONUNBUFFERED=1

log() { echo "[device_check $(date -u +%H:%M:%S)] $*" >&2; }
emit() { echo "$1" | tee -a "$LINES"; }
pip_install() {
  if [[ -n "${WHEELS:-}" ]]; then
    "$PY" -m pip install -q --no-index --find-links "$WHEELS" "$@"
  else
    "$PY" -m pip install -q "$@"
  fi
}

if [[ -z "${NO_INSTALL:-}" ]]; then
  log "installing ${TORCH_SPEC:-torch} (CUDA build) and aydiv"
  if [[ -n "${TORCH_INDEX_URL:-}" && -z "${WHEELS:-}" ]]; then
    "$PY" -m pip install -q --index-url "$TORCH_INDEX_URL" "${TORCH_SPEC:-torch}"
  else
    pip_install "${TORCH_SPEC:-torch}"
  fi
  pip_install -e ".[dev]"
  # aydiv depends on `spconv` (the CPU build); on CUDA it is replaced by the spconv-cuXYZ of
  # torch's CUDA version (both install the same package, so only one may stay installed)
  SPCONV=$("$PY" -c "import torch; from aydiv_cli.environment import recommended_spconv as r; print(r(torch.version.cuda))")
  if [[ "$SPCONV" != spconv-cu* ]]; then
    log "no spconv CUDA build for this torch: $SPCONV"
    exit 1
  fi
  "$PY" -m pip uninstall -q -y spconv cumm || true
  log "installing $SPCONV"
  pip_install "$SPCONV"
fi

log "aydiv doctor"
"$PY" -m aydiv_cli doctor --json --cache-dir "$CACHE" >"$OUT/doctor.json" || {
  "$PY" -m aydiv_cli doctor --cache-dir "$CACHE" || true
  log "aydiv doctor found a problem (above): fix it first"
  exit 1
}
"$PY" -m aydiv_cli doctor --cache-dir "$CACHE" >&2
if [[ "$DEVICE" == cuda ]] && ! "$PY" -c "import torch, sys; sys.exit(not torch.cuda.is_available())"; then
  log "no CUDA device visible to torch: nothing to check on the GPU"
  exit 1
fi
emit "$("$PY" - "$OUT/doctor.json" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))
print(json.dumps({"check": "doctor", "torch": d["torch"]["version"],
                  "cuda_runtime": d["cuda"]["runtime"], "driver": d["cuda"]["driver"],
                  "cudnn": d["cuda"]["cudnn"], "spconv": d["spconv"]["distributions"],
                  "gpus": [f"{g['name']} {g['memory_gib']} GiB" for g in d["cuda"]["gpus"]]}))
PY
)"

log "pytest -m cuda"
set +e
"$PY" -m pytest -q -m cuda -rs tests 2>&1 | tee "$OUT/pytest-cuda.log" >&2
rc=${PIPESTATUS[0]}
set -e
emit "{\"check\": \"pytest_cuda\", \"exit_code\": $rc, \"summary\": \"$(tail -n 1 "$OUT/pytest-cuda.log" | tr -d '"=')\"}"

log "train $PRESET for $STEPS steps with mixed precision on $DEVICE"
"$PY" -m aydiv_cli convert --preset "$PRESET" --cache-dir "$CACHE" --workers "$WORKERS" >&2
"$PY" -m aydiv_cli depth --preset "$PRESET" --cache-dir "$CACHE" --workers "$WORKERS" >&2
"$PY" -m aydiv_cli train --preset "$PRESET" --cache-dir "$CACHE" --out "$RUN" --device "$DEVICE" \
  --workers "$WORKERS" --threads 4 --max-steps "$STEPS" --set train.amp=true \
  --set train.val.every=0 --json >"$OUT/train.json"
"$PY" -m aydiv_cli infer --run "$RUN" --cache-dir "$CACHE" --device "$DEVICE" --workers "$WORKERS" \
  --json >"$OUT/infer.json"
"$PY" -m aydiv_cli eval --run "$RUN" --cache-dir "$CACHE" --json >"$OUT/eval.json"
emit "$("$PY" - "$OUT" "$PRESET" <<'PY'
import json, sys
from pathlib import Path
out, preset = Path(sys.argv[1]), sys.argv[2]
t = json.loads((out / "train.json").read_text())
i = json.loads((out / "infer.json").read_text())
e = json.loads((out / "eval.json").read_text())
print(json.dumps({"check": "train", "preset": preset, "steps": t["global_step"],
                  "precision": t.get("precision"), "frames_per_s": t["frames_per_s"],
                  "gpu_mem_peak_mb": t.get("gpu_mem_peak_mb"),
                  "skipped_steps": t["skipped_steps"]}))
print(json.dumps({"check": "infer", "preset": preset, "frames": i.get("frames"),
                  "frames_per_s": i.get("frames_per_s"),
                  "model_frames_per_s": i.get("model_frames_per_s")}))
print(json.dumps({"check": "eval", "preset": preset, "headline": e.get("headline")}))
PY
)"

log "inference latency at batch 1 (synth, Waymo-size) and a waymo training step"
"$PY" benchmarks/bench_model.py --device "$DEVICE" --preset "$PRESET" --variants gcfat-sffa-vga \
  --threads default --repeat 10 --amp --train-batch 4 ${SKIP_WAYMO:+--skip-waymo} \
  >"$OUT/bench_model.jsonl"
while read -r line; do
  emit "$("$PY" -c '
import json, sys
d = json.loads(sys.argv[1])
keys = ("preset", "variant", "points", "cameras", "image_input", "precision",
        "latency_ms_median", "latency_ms_best", "peak_mem_mb", "train_batch",
        "train_step_ms", "train_peak_mem_mb", "error")
print(json.dumps({"check": "latency_batch1", **{k: d[k] for k in keys if k in d}}))
' "$line")"
done <"$OUT/bench_model.jsonl"
log "done: $LINES"
