#!/usr/bin/env bash
# Regenerates the VDEN training and held-out data from the three phantom families, trains the
# small network in two stages and exports assets/vden-small.onnx + assets/vden-small.json.
#
#   tools/vden/regenerate.sh            # from the repository root
#
# Stage 1 (the base): 3000 Adam steps, batch 8, from a fresh network, with the scale-and-shift-
# invariant trimmed loss + gradient matching only. VDEN_BASE picks where it comes from:
#   git   (default) recover it from the ONNX model shipped at commit VDEN_BASE_REV (73bbfb2, sha256
#         354de7ff...; it was trained by exactly this stage) with recover.py, which checks the
#         recovered PyTorch network against ONNX Runtime (max |diff| <= 1e-4). This is how the
#         shipped model was made.
#   train retrain it (about 15-40 min on one thread); the same seed and data, but not bit-identical
#         to the recovered one across PyTorch versions.
# Stage 2 (the fine-tune): VDEN_STEPS (default 8000) steps from the base, adding the far-field
# term (losses.far_field_loss, weight 1) aimed at the deep-region IoU, learning rate 2.5e-4 with a
# 200-step warm-up and cosine decay; the held-out sets are evaluated (logged only) every 2000 steps.
# Stage 3: VDEN_STEPS3 (default 2400) more steps from stage 2, the same loss, learning rate 1e-4
# (100-step warm-up, cosine), batch-order seed 1. The card's training.stages lists all three.
# Stage 3b (opt-in, VDEN_ANAT_STEPS > 0; off by default): VDEN_ANAT_STEPS steps from stage 3 on
# the task sets plus renders of VDEN_ANAT_COUNT (default 24) of the benchmark's randomised
# anatomies (`endotwin phantom anatomy`, anal canal to caecum, rigid wall, Task 3's scene) of the
# training seed 5001, VDEN_ANAT_FRAMES (default 100) each, learning rate 1e-4, batch-order seed 2.
# Four anatomies of seed 8001 are the validation set, the only anatomies any choice looks at; the
# held-out anatomies of `endotwin depth-eval` (seed 9001) are never rendered here. 2400 steps
# moved the validation anatomies' deep-region IoU from 84.3 to 84.6 % (docs/vden.md), so the
# shipped model is stage 3's.
# VDEN_STAGE3=REV skips stages 1-3 and recovers their result from the float model shipped at
# commit REV (recover.py, as the base), e.g. VDEN_STAGE3=cc94488 VDEN_ANAT_STEPS=2400 to repeat
# that experiment without the hour of stages 2-3.
# Stage 4: the float model quantized to 8 bits (tools/vden/quantize.py; assets/vden-small-int8.*),
# the model the scenarios run by default.
#
# Environment: PYTHON (default: python3 with requirements.txt installed), ENDOTWIN (default:
# scripts/endotwin), VDEN_FRAMES (frames per training set, default 1000), VDEN_STEPS (stage-2
# steps, default 8000), VDEN_STEPS3 (stage-3 steps, default 2400), VDEN_BASE (git or train), VDEN_BASE_REV (default 73bbfb2), VDEN_DATA
# (default tools/vden/data, ignored by git).
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PYTHON:-python3}
EN=${ENDOTWIN:-scripts/endotwin}
N=${VDEN_FRAMES:-1000}
STEPS=${VDEN_STEPS:-8000}
STEPS3=${VDEN_STEPS3:-2400}
BASE=${VDEN_BASE:-git}
REV=${VDEN_BASE_REV:-73bbfb2}
D=${VDEN_DATA:-tools/vden/data}
mkdir -p "$D"
# render_set OUT SCENARIO FRAMES SEED: a randomised `endotwin render` set, kept if already there.
render_set() { [ -f "$1/summary.json" ] || "$EN" render "$2" --frames "$3" --seed "$4" --randomize --out "$1" >/dev/null; }
train=()
# Training: the three task phantoms, two seeds each, randomised lights/material/noise.
for t in 1 2 3; do
  for seed in 101 102; do
    out="$D/train-task$t-s$seed"
    render_set "$out" "scenarios/task$t.toml" "$N" "$seed"
    train+=("$out")
  done
done
# Held out: other seeds on each task phantom, and a generated phantom never trained on.
evals=()
for t in 1 2 3; do
  out="$D/eval-task$t-s901"
  render_set "$out" "scenarios/task$t.toml" 200 901
  evals+=("task$t=$out")
done
out="$D/eval-heldout-s902"
render_set "$out" tools/vden/heldout_phantom.toml 200 902
evals+=("heldout_phantom=$out")
mkdir -p tools/vden/runs
R=tools/vden/runs
STAGE3=${VDEN_STAGE3:-}
ANAT_STEPS=${VDEN_ANAT_STEPS:-0}
ANAT_COUNT=${VDEN_ANAT_COUNT:-24}
ANAT_FRAMES=${VDEN_ANAT_FRAMES:-100}
if [ -n "$STAGE3" ]; then
  git show "$STAGE3:assets/vden-small.onnx" >"$R/stage3.onnx"
  git show "$STAGE3:assets/vden-small.json" >"$R/stage3.json"
  "$PY" tools/vden/recover.py --onnx "$R/stage3.onnx" --out "$R/stage3.pt" --image "$D/eval-task3-s901/rgb/00050.png"
else
case "$BASE" in
  git)
    git show "$REV:assets/vden-small.onnx" >"$R/base.onnx"
    git show "$REV:assets/vden-small.json" >"$R/base.json"
    "$PY" tools/vden/recover.py --onnx "$R/base.onnx" --out "$R/base.pt" --image "$D/eval-task3-s901/rgb/00050.png" ;;
  train)
    nice -n 10 "$PY" tools/vden/train.py --data "${train[@]}" --preset small --steps 3000 --batch 8 --seed 0 \
      --out "$R/base.pt" --log "$R/base.log" ;;
  *) echo "VDEN_BASE must be git or train, not '$BASE'" >&2; exit 2 ;;
esac
# Stage 2. train.py evaluates the held-out sets at the end and writes runs/<out>.eval.json.
nice -n 10 "$PY" tools/vden/train.py --data "${train[@]}" --eval "${evals[@]}" --preset small --steps "$STEPS" --batch 8 --seed 0 \
  --lr 2.5e-4 --warmup 200 --init "$R/base.pt" --far-weight 1.0 --eval-every 2000 \
  --out "$R/stage2.pt" --log "$R/stage2.log"
# Stage 3: a second, shorter cosine cycle at a lower rate and another batch order.
nice -n 10 "$PY" tools/vden/train.py --data "${train[@]}" --eval "${evals[@]}" --preset small --steps "$STEPS3" --batch 8 --seed 1 \
  --lr 1e-4 --warmup 100 --init "$R/stage2.pt" --far-weight 1.0 \
  --out "$R/stage3.pt" --log "$R/stage3.log"
fi
# Stage 3b: the anatomies (training seed 5001; validation seed 8001), when asked for.
# anatomy_set OUT SEED INDEX FRAMES RENDER_SEED: renders one anatomy's scenario.
anatomy_set() {
  [ -f "$1/summary.json" ] && return
  mkdir -p "$1"
  "$EN" phantom anatomy --seed "$2" --index "$3" --tissue rigid --out "$1.toml" >/dev/null
  "$EN" render "$1.toml" --frames "$4" --seed "$5" --randomize --out "$1" >/dev/null
}
if [ "$ANAT_STEPS" -gt 0 ]; then
anat=()
for k in $(seq 0 $((ANAT_COUNT - 1))); do
  out="$D/train-anatomy-s5001-$k"
  anatomy_set "$out" 5001 "$k" "$ANAT_FRAMES" 101
  anat+=("$out")
done
for k in 0 1 2 3; do
  out="$D/val-anatomy-s8001-$k"
  anatomy_set "$out" 8001 "$k" 50 903
  evals+=("val_anatomy$k=$out")
done
nice -n 10 "$PY" tools/vden/train.py --data "${train[@]}" "${anat[@]}" --eval "${evals[@]}" --preset small --steps "$ANAT_STEPS" --batch 8 --seed 2 \
  --lr 1e-4 --warmup 100 --init "$R/stage3.pt" --far-weight 1.0 --eval-every 800 \
  --out "$R/vden-small.pt" --log "$R/train.log"
else
  cp "$R/stage3.pt" "$R/vden-small.pt"
  cp "$R/stage3.log" "$R/train.log" 2>/dev/null || true
  [ -f "$R/stage3.eval.json" ] && cp "$R/stage3.eval.json" "$R/vden-small.eval.json"
fi
if [ "$ANAT_STEPS" -gt 0 ]; then
  cat "$R"/stage2.log "$R"/stage3.log "$R/train.log" 2>/dev/null >assets/vden-small.train.log || true
else
  cat "$R/stage2.log" "$R/train.log" >assets/vden-small.train.log
fi
cp tools/vden/runs/vden-small.eval.json assets/vden-small.eval.json
"$PY" tools/vden/export.py --checkpoint tools/vden/runs/vden-small.pt --out assets/vden-small.onnx \
  --train-log tools/vden/runs/train.log --command "tools/vden/regenerate.sh (VDEN_FRAMES=$N VDEN_STEPS=$STEPS VDEN_STEPS3=$STEPS3 VDEN_BASE=$BASE VDEN_BASE_REV=$REV VDEN_STAGE3=$STAGE3 VDEN_ANAT_STEPS=$ANAT_STEPS VDEN_ANAT_COUNT=$ANAT_COUNT VDEN_ANAT_FRAMES=$ANAT_FRAMES)"
# Stage 4: the 8-bit model the scenarios run (tools/vden/quantize.py), calibrated on 100 more
# training-seed renders of each task phantom (never the held-out sets).
calib=()
for t in 1 2 3; do
  out="$D/calib-task$t-s101"
  render_set "$out" "scenarios/task$t.toml" 100 101
  calib+=("$out")
done
"$PY" tools/vden/quantize.py --model assets/vden-small.onnx --out assets/vden-small-int8.onnx --calib "${calib[@]}" \
  --eval "${evals[@]}" --command "tools/vden/regenerate.sh (stage 4)"
# The Rust inference tests' fixtures (controller/tests/vden_onnx.rs).
"$PY" tools/vden/make_fixture.py --model assets/vden-small.onnx --image "$D/eval-task3-s901/rgb/00050.png" --out controller/tests/fixtures/vden
"$PY" tools/vden/make_fixture.py --model assets/vden-small-int8.onnx --image "$D/eval-task3-s901/rgb/00050.png" --out controller/tests/fixtures/vden-int8
