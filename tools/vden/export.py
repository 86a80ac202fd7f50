"""Exports a trained VDEN checkpoint to ONNX with a JSON model card beside it.

    python tools/vden/export.py --checkpoint runs/vden-small.pt --out assets/vden-small.onnx \
        --train-log runs/train.log --command "tools/vden/regenerate.sh"

The card (`<out>.json`) says what the Rust side (controller/src/vden.rs) needs: the input
tensor's name and shape, the normalisation, and the output's meaning; plus the training data's
hash, the evaluation figures and the training command.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import data  # noqa: E402
import model  # noqa: E402


def export(checkpoint: Path, out: Path, opset: int = 17) -> tuple[model.Vden, dict]:
    ck = torch.load(checkpoint, map_location="cpu", weights_only=False)
    cfg_d = dict(ck["config"])
    cfg_d["taps"] = tuple(cfg_d["taps"])
    cfg = model.VdenConfig(**cfg_d)
    net = model.Vden(cfg)
    net.load_state_dict(ck["state_dict"])
    net.eval()
    x = torch.zeros(1, 3, cfg.image_size, cfg.image_size)
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.onnx.export(net, (x,), str(out), input_names=["image"], output_names=["depth"], opset_version=opset, dynamo=False)
    return net, ck


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True, type=Path)
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--opset", type=int, default=17)
    ap.add_argument("--train-log", type=Path)
    ap.add_argument("--command", default="")
    a = ap.parse_args(argv)
    net, ck = export(a.checkpoint, a.out, a.opset)
    cfg = net.cfg
    ev_path = a.checkpoint.with_suffix(".eval.json")
    evaluation = json.loads(ev_path.read_text()) if ev_path.exists() else None
    log_tail = a.train_log.read_text().splitlines()[-3:] if a.train_log and a.train_log.exists() else []
    card = {
        "model": "vden",
        "preset": ck.get("preset"),
        "onnx": a.out.name,
        "onnx_sha256": hashlib.sha256(a.out.read_bytes()).hexdigest(),
        "opset": a.opset,
        "config": cfg.to_dict(),
        "input": {
            "name": "image",
            "shape": [1, 3, cfg.image_size, cfg.image_size],
            "layout": "NCHW, RGB, top row first",
            "preprocess": "centre-crop the frame to a square, resize (bilinear) to the input size",
            "normalisation": {"scale": 1.0 / 255.0, "mean": list(data.MEAN), "std": list(data.STD), "formula": "x = (rgb / 255 - mean) / std"},
        },
        "output": {
            "name": "depth",
            "shape": [1, 1, cfg.image_size, cfg.image_size],
            "meaning": "relative_depth",
            "description": "depth along the pixel's ray up to an unknown positive scale and shift (larger = farther); NOT inverse depth",
        },
        "training": {
            "data_sha256": ck.get("data_sha256"),
            "steps": ck.get("step"),
            "init": ck.get("init"),
            "init_steps": ck.get("init_steps", 0),
            "argv": ck.get("argv"),
            "command": a.command,
            "log_tail": log_tail,
            "loss": ck.get("loss", "scale-and-shift-invariant trimmed absolute error (Ranftl et al. 2020) + 0.5 x multi-scale gradient matching"),
            "stages": ck.get("stages"),
        },
        "evaluation": evaluation,
    }
    card_path = a.out.with_suffix(".json")
    card_path.write_text(json.dumps(card, indent=2) + "\n")
    # Sanity: ONNX Runtime reproduces PyTorch on a random input.
    try:
        import onnxruntime as ort

        x = np.random.default_rng(0).standard_normal((1, 3, cfg.image_size, cfg.image_size)).astype(np.float32)
        sess = ort.InferenceSession(str(a.out), providers=["CPUExecutionProvider"])
        y = sess.run(None, {"image": x})[0]
        with torch.no_grad():
            yt = net(torch.from_numpy(x)).numpy()
        print(f"onnxruntime vs torch: max |diff| = {np.abs(y - yt).max():.2e}")
    except ImportError:
        print("onnxruntime not installed; skipped the ONNX check")
    print(f"wrote {a.out} ({a.out.stat().st_size / 1e6:.1f} MB) and {card_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
