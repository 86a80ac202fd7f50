#!/usr/bin/env bash
# Regenerates the VDEN training and held-out data from the three phantom families, retrains
# the small network and exports assets/vden-small.onnx + assets/vden-small.json.
#
#   tools/vden/regenerate.sh            # from the repository root
#
# Environment: PYTHON (default: python3 with requirements.txt installed), ENDOTWIN (default:
# scripts/endotwin), VDEN_FRAMES (frames per training set, default 1000), VDEN_STEPS (default
# 3000), VDEN_DATA (default tools/vden/data, ignored by git).
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PYTHON:-python3}
EN=${ENDOTWIN:-scripts/endotwin}
N=${VDEN_FRAMES:-1000}
STEPS=${VDEN_STEPS:-3000}
D=${VDEN_DATA:-tools/vden/data}
mkdir -p "$D"
train=()
# Training: the three task phantoms, two seeds each, randomised lights/material/noise.
for t in 1 2 3; do
  for seed in 101 102; do
    out="$D/train-task$t-s$seed"
    [ -f "$out/summary.json" ] || "$EN" render "scenarios/task$t.toml" --frames "$N" --seed "$seed" --randomize --out "$out" >/dev/null
    train+=("$out")
  done
done
# Held out: other seeds on each task phantom, and a generated phantom never trained on.
evals=()
for t in 1 2 3; do
  out="$D/eval-task$t-s901"
  [ -f "$out/summary.json" ] || "$EN" render "scenarios/task$t.toml" --frames 200 --seed 901 --randomize --out "$out" >/dev/null
  evals+=("task$t=$out")
done
out="$D/eval-heldout-s902"
[ -f "$out/summary.json" ] || "$EN" render tools/vden/heldout_phantom.toml --frames 200 --seed 902 --randomize --out "$out" >/dev/null
evals+=("heldout_phantom=$out")
mkdir -p tools/vden/runs
nice -n 10 "$PY" tools/vden/train.py --data "${train[@]}" --preset small --steps "$STEPS" --batch 8 --seed 0 \
  --out tools/vden/runs/vden-small.pt --log tools/vden/runs/train.log
"$PY" tools/vden/evaluate.py --checkpoint tools/vden/runs/vden-small.pt --eval "${evals[@]}"
cp tools/vden/runs/train.log assets/vden-small.train.log
cp tools/vden/runs/vden-small.eval.json assets/vden-small.eval.json
"$PY" tools/vden/export.py --checkpoint tools/vden/runs/vden-small.pt --out assets/vden-small.onnx \
  --train-log tools/vden/runs/train.log --command "tools/vden/regenerate.sh (VDEN_FRAMES=$N VDEN_STEPS=$STEPS)"
# The Rust inference test's fixture (controller/tests/vden_onnx.rs).
"$PY" tools/vden/make_fixture.py --model assets/vden-small.onnx --image "$D/eval-task3-s901/rgb/00050.png" --out controller/tests/fixtures/vden
