"""Writes the fixture of the Rust inference test (controller/tests/vden_onnx.rs): ONNX Runtime's
Python output for fixed inputs of the shipped model.

    python tools/vden/make_fixture.py --model assets/vden-small.onnx --out controller/tests/fixtures/vden

Files (raw little-endian): `input.f32` (a seeded normal NCHW tensor) and `output.f32` (the
network's output for it); `rgb.u8` (an RGB8 H x W x 3 image rendered by the twin) and
`rgb_output.f32` (the output for that image after the card's preprocessing, done here by
data.normalise); `fixture.json` (shapes, the model's SHA-256).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import onnxruntime as ort
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parent))
import data  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", required=True, type=Path)
    ap.add_argument("--image", type=Path, help="an RGB PNG of the model's input size (default: a synthetic gradient)")
    ap.add_argument("--out", required=True, type=Path)
    a = ap.parse_args()
    card = json.loads(a.model.with_suffix(".json").read_text())
    n, c, h, w = card["input"]["shape"]
    sess = ort.InferenceSession(str(a.model), providers=["CPUExecutionProvider"])
    a.out.mkdir(parents=True, exist_ok=True)
    x = np.random.default_rng(1234).standard_normal((n, c, h, w)).astype(np.float32)
    y = sess.run(None, {card["input"]["name"]: x})[0].astype(np.float32)
    x.astype("<f4").tofile(a.out / "input.f32")
    y.astype("<f4").tofile(a.out / "output.f32")
    if a.image:
        rgb = np.asarray(Image.open(a.image).convert("RGB"), dtype=np.uint8)
    else:
        yy, xx = np.mgrid[0:h, 0:w]
        rgb = np.stack([(xx * 2) % 256, (yy * 2) % 256, (xx + yy) % 256], axis=-1).astype(np.uint8)
    if rgb.shape != (h, w, 3):
        raise SystemExit(f"{a.image}: image is {rgb.shape}, the model needs {(h, w, 3)}")
    yr = sess.run(None, {card["input"]["name"]: data.normalise(rgb[None])})[0].astype(np.float32)
    rgb.tofile(a.out / "rgb.u8")
    yr.astype("<f4").tofile(a.out / "rgb_output.f32")
    meta = {
        "model_sha256": hashlib.sha256(a.model.read_bytes()).hexdigest(),
        "input_shape": [n, c, h, w],
        "output_shape": list(y.shape),
        "onnxruntime": ort.__version__,
        "image": str(a.image) if a.image else "synthetic gradient",
    }
    (a.out / "fixture.json").write_text(json.dumps(meta, indent=2) + "\n")
    print(f"wrote {a.out}: output range [{y.min():.4f}, {y.max():.4f}]")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
