"""Recovers a VDEN PyTorch checkpoint from an exported ONNX model's initializers.

    python tools/vden/recover.py --onnx assets/vden-small.onnx --preset small --out runs/base.pt \
        [--image DIR/rgb/00050.png]

torch.onnx.export keeps most parameters under their state_dict names; the Linear weights become
anonymous `onnx::MatMul_*` initializers holding W^T. Each is matched to its layer through the graph:
the MatMul that reads it feeds an Add whose other input is the layer's named bias. Parameters the
traced graph never used (fusion[3].rcu1: the coarsest fusion block has no skip input) keep their
fresh initialisation. The recovered network is checked against ONNX Runtime on one input; the
script fails if they differ by more than --tol.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import onnx
import torch
from onnx import numpy_helper

sys.path.insert(0, str(Path(__file__).resolve().parent))
import data  # noqa: E402
import model  # noqa: E402


def recover(onnx_path: Path, preset: str) -> tuple[model.Vden, list[str]]:
    m = onnx.load(str(onnx_path))
    inits = {i.name: numpy_helper.to_array(i) for i in m.graph.initializer}
    consumers: dict[str, list] = {}
    for node in m.graph.node:
        for inp in node.input:
            consumers.setdefault(inp, []).append(node)
    net = model.build(preset)
    sd = net.state_dict()
    new = {}
    for name, t in sd.items():
        if name in inits:
            new[name] = torch.from_numpy(inits[name].copy()).reshape(t.shape)
    for name, arr in inits.items():
        if name in sd:
            continue
        mm = [n for n in consumers.get(name, []) if n.op_type == "MatMul"]
        if len(mm) != 1:
            raise SystemExit(f"{onnx_path}: initializer {name} is not read by exactly one MatMul")
        adds = [n for n in consumers.get(mm[0].output[0], []) if n.op_type == "Add"]
        bias = [i for a in adds for i in a.input if i.endswith(".bias") and i in sd]
        if len(bias) != 1:
            raise SystemExit(f"{onnx_path}: cannot match initializer {name} to a layer (bias candidates {bias})")
        wname = bias[0][: -len(".bias")] + ".weight"
        if sd[wname].shape != arr.T.shape:
            raise SystemExit(f"{onnx_path}: {name} has shape {arr.shape}, {wname} needs {tuple(sd[wname].shape)} transposed")
        new[wname] = torch.from_numpy(arr.T.copy())
    unused = [k for k in sd if k not in new]
    for k in unused:
        new[k] = sd[k]
    net.load_state_dict(new)
    net.eval()
    return net, unused


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--onnx", required=True, type=Path)
    ap.add_argument("--preset", default="small", choices=sorted(model.PRESETS))
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--image", type=Path, help="an RGB frame for the ONNX Runtime check (default: random input)")
    ap.add_argument("--tol", type=float, default=1e-4)
    ap.add_argument("--step", type=int, help="training steps the ONNX model had (default: its card's training.steps)")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(0)  # the unused parameters' initialisation
    net, unused = recover(a.onnx, a.preset)
    cfg = net.cfg
    if a.image:
        from PIL import Image

        x = data.normalise(np.asarray(Image.open(a.image).convert("RGB"), dtype=np.uint8)[None])
    else:
        x = np.random.default_rng(0).standard_normal((1, 3, cfg.image_size, cfg.image_size)).astype(np.float32)
    import onnxruntime as ort

    sess = ort.InferenceSession(str(a.onnx), providers=["CPUExecutionProvider"])
    y = sess.run(None, {"image": x})[0]
    with torch.no_grad():
        yt = net(torch.from_numpy(x)).numpy()
    diff = float(np.abs(y - yt).max())
    print(f"recovered {a.onnx}: unused by the graph {unused}; onnxruntime vs torch max |diff| = {diff:.2e} (output range {y.min():.3f}..{y.max():.3f})")
    if not diff <= a.tol:
        raise SystemExit(f"{a.onnx}: recovered network differs from ONNX Runtime by {diff:.2e} > {a.tol}")
    # The training record of the recovered model, from its card (`<onnx>.json`) where there is one.
    import hashlib
    import json

    card_path = a.onnx.with_suffix(".json")
    tr = json.loads(card_path.read_text()).get("training", {}) if card_path.exists() else {}
    onnx_sha = hashlib.sha256(a.onnx.read_bytes()).hexdigest()
    step = a.step if a.step is not None else int(tr.get("steps") or 0)
    prev = tr.get("stages") or [{"step": step, "data_sha256": tr.get("data_sha256"), "loss": tr.get("loss"), "argv": tr.get("argv")}]
    stages = [dict(st) for st in prev]
    stages[-1]["onnx_sha256"] = onnx_sha
    a.out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(
        {"config": cfg.to_dict(), "preset": a.preset, "state_dict": net.state_dict(), "step": step, "data_sha256": tr.get("data_sha256"),
         "loss": tr.get("loss"), "argv": tr.get("argv"), "recovered_from": f"{a.onnx} (sha256 {onnx_sha})", "stages": stages},
        a.out,
    )
    print(f"wrote {a.out} (step {step}, {len(stages)} stage(s))")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
