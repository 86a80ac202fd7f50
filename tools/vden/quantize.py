"""Quantizes the exported VDEN network to 8-bit integers (static, QDQ) and writes its card.

    python tools/vden/quantize.py --model assets/vden-small.onnx --out assets/vden-small-int8.onnx \
        --calib DIR [DIR ...] [--eval task1=DIR ...] [--exclude NODE ...]

Method (ONNX Runtime's `quantize_static`): per-output-channel symmetric int8 weights, per-tensor
asymmetric uint8 activations with min-max ranges calibrated on the `--calib` frames (training
renders, never the held-out sets), QDQ format, applied to every Conv, Gemm and MatMul except
`--exclude`. The default keeps three convolutions in float: the patch embedding (the first
layer: quantizing the network's input put many of the 256 normalised grey levels on rounding
ties, so a last-bit difference in the preprocessing, Rust's `rgb * (scale / std) - mean / std`
against Python's `(rgb / 255 - mean) / std`, moved outputs by up to 0.19 of a 0..5 range; with
it in float the two agree exactly) and the last two of the depth head (the 32 -> 16 3 x 3 and
the 16 -> 1 output projection). Measured on the held-out sets (seed 901/902; float model ->
8 bits), deep-region IoU of tasks 1-3 and the unseen phantom, Task 1 AbsRel, ms a frame (one
thread, loaded machine; the float model 6.7 ms):
everything quantized, 96.19/94.36/91.95/90.78 -> 95.57/93.93/91.56/90.50 %, 0.035 -> 0.047,
3.8 ms; the two head convolutions in float, 95.99/94.27/91.76/90.75 %, 0.037, 4.1 ms; the
default, 96.06/94.15/91.85/90.55 %, 0.036, 4.2 ms. ONNX Runtime runs the QDQ pairs as integer
kernels (VNNI / AMX on x86); on a CPU without VNNI its u8 x s8 products can saturate, so check
`endotwin depth-eval --model` on the target machine, or use the float model.

The card (`<out>.json`) is the float model's with `onnx`, `onnx_sha256`, a `quantization` section
(method, calibration data hash and frame count, excluded nodes, the float model's hash) and the
held-out evaluation of both models, measured here with ONNX Runtime.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
from onnxruntime.quantization import CalibrationDataReader, CalibrationMethod, QuantFormat, QuantType, quantize_static
from onnxruntime.quantization.shape_inference import quant_pre_process

sys.path.insert(0, str(Path(__file__).resolve().parent))
import data  # noqa: E402
import losses  # noqa: E402

DEFAULT_EXCLUDE = ["/embed/Conv", "/head/head.2/Conv", "/head/head.4/Conv"]
OPS = ["Conv", "Gemm", "MatMul"]


class Frames(CalibrationDataReader):
    """Feeds the calibration frames one at a time (batch 1, as the controller runs)."""

    def __init__(self, x: np.ndarray, name: str):
        self.x, self.name, self.i = x, name, 0

    def get_next(self):
        if self.i >= len(self.x):
            return None
        self.i += 1
        return {self.name: self.x[self.i - 1 : self.i]}


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def evaluate(model: Path, sets: dict[str, Path], input_name: str) -> dict:
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    s = ort.InferenceSession(str(model), so, providers=["CPUExecutionProvider"])
    out = {}
    for name, folder in sets.items():
        rgb, depth = data.load_dataset(folder)
        x = data.normalise(rgb)
        pred = np.concatenate([s.run(None, {input_name: x[i : i + 1]})[0][:, 0] for i in range(len(x))])
        out[name] = losses.evaluate(pred, depth)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True, type=Path, help="the float ONNX model (its card beside it)")
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--calib", required=True, nargs="+", type=Path, help="`endotwin render` folders")
    ap.add_argument("--eval", nargs="*", default=[], help="NAME=DIR held-out sets, evaluated for the card")
    ap.add_argument("--exclude", nargs="*", default=DEFAULT_EXCLUDE, help="node names kept in float")
    ap.add_argument("--command", default="tools/vden/quantize.py", help="recorded in the card")
    a = ap.parse_args(argv)
    card = json.loads(a.model.with_suffix(".json").read_text())
    input_name = card["input"]["name"]
    rgb, _ = data.load_many(a.calib)
    x = data.normalise(rgb)
    with tempfile.TemporaryDirectory() as tmp:
        pre = Path(tmp) / "pre.onnx"
        quant_pre_process(str(a.model), str(pre), skip_symbolic_shape=True)
        names = {n.name for n in onnx.load(str(pre)).graph.node}
        missing = [n for n in a.exclude if n not in names]
        if missing:
            raise SystemExit(f"{a.model}: --exclude names nodes the model does not have: {missing}")
        a.out.parent.mkdir(parents=True, exist_ok=True)
        quantize_static(
            str(pre), str(a.out), Frames(x, input_name), quant_format=QuantFormat.QDQ, op_types_to_quantize=OPS,
            per_channel=True, activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
            calibrate_method=CalibrationMethod.MinMax, nodes_to_exclude=list(a.exclude),
            extra_options={"ActivationSymmetric": False, "WeightSymmetric": True},
        )
    sets = dict(s.split("=", 1) for s in a.eval)
    sets = {k: Path(v) for k, v in sets.items()}
    card["onnx"] = a.out.name
    card["onnx_sha256"] = sha256(a.out)
    card["quantization"] = {
        "method": "onnxruntime.quantization.quantize_static, QDQ, MinMax calibration",
        "weights": "int8, symmetric, per output channel",
        "activations": "uint8, asymmetric, per tensor",
        "ops": OPS,
        "excluded_nodes": list(a.exclude),
        "onnxruntime": ort.__version__,
        "float_model": a.model.name,
        "float_model_sha256": sha256(a.model),
        "calibration_frames": int(len(x)),
        "calibration_data_sha256": data.hash_datasets(a.calib),
        "calibration_sets": [str(p) for p in a.calib],
        "command": a.command,
    }
    if sets:
        card["quantization"]["evaluation"] = {"float": evaluate(a.model, sets, input_name), "int8": evaluate(a.out, sets, input_name)}
    a.out.with_suffix(".json").write_text(json.dumps(card, indent=1) + "\n")
    for k, v in card["quantization"].get("evaluation", {}).get("int8", {}).items():
        f = card["quantization"]["evaluation"]["float"][k]
        print(f"{k}: deep IoU {100 * f['deep_iou']:.2f} -> {100 * v['deep_iou']:.2f} %, AbsRel {f['abs_rel']:.4f} -> {v['abs_rel']:.4f}")
    print(f"wrote {a.out} ({a.out.stat().st_size} bytes) and {a.out.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
