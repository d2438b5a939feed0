#!/usr/bin/env bash
# Issue 13 acceptance runs (docs/fidelity.md): CAD car, chair, sofa at 24 views per model and
# procedural car (100 objects), SIFT and MobileNet, plus CAD car at 60 views (SIFT). For each:
# bench_levers.py (reconstruction: chamfer, depth error, rotation_deg, depth_scale; the default and
# the pre-issue inlier layout) and `vvn eval dense` on the same network. Reports under $WORK.
# Usage: benchmarks/fidelity_runs.sh [WORK] [FEATURES...]   (default: out/fidelity sift mobilenet)
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
PY=${PY:-$ROOT/.venv/bin/python}
WORK=${1:-$ROOT/out/fidelity}
shift || true
FEATS=${*:-sift mobilenet}
SHARED=$ROOT/../shared
W=$SHARED/models/mobilenet_v2_1.0_224_quant.tflite
mkdir -p "$WORK"
make() {  # name, then the collection-make arguments
  local name=$1; shift
  [ -f "$WORK/$name/manifest.json" ] || "$PY" -m vvn collection make "$@" --seed 0 --out "$WORK/$name"
}
make cad-car cad "$SHARED/data/pascal3d_cad" --class car --views 24
make cad-chair cad "$SHARED/data/pascal3d_cad" --class chair --views 24
make cad-sofa cad "$SHARED/data/pascal3d_cad" --class sofa --views 24
make procedural-car procedural car --instances 100
make cad-car60 cad "$SHARED/data/pascal3d_cad" --class car --views 60
for feat in $FEATS; do
  extra=(); [ "$feat" = mobilenet ] && extra=(--weights "$W")
  for name in cad-car cad-chair cad-sofa procedural-car cad-car60; do
    [ "$name" = cad-car60 ] && [ "$feat" != sift ] && continue
    out=$WORK/$name.$feat
    [ -f "$out.levers.json" ] || "$PY" "$ROOT/benchmarks/bench_levers.py" "$WORK/$name" --out "$out" \
      --features "$feat" "${extra[@]}" --variants paper,inliers8 > "$out.levers.json"
    [ -f "$out/dense.json" ] || "$PY" -m vvn eval dense "$WORK/$name" --out "$out" --backend "$feat" "${extra[@]}" -q
    echo "[fidelity_runs] $name $feat done $(date -u +%H:%M:%S)" >&2
  done
done
