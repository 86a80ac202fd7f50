"""Evaluates a VDEN checkpoint on held-out `endotwin render` sets and writes `<checkpoint>.eval.json`.

    python tools/vden/evaluate.py --checkpoint runs/vden-small.pt --eval task1=DIR ... [--threads 1]

Figures per set (see losses.evaluate): AbsRel and delta < 1.25 after least-squares scale and
shift alignment to metric ray depth, and the deep-region IoU of the deepest 5 % of pixels.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import data  # noqa: E402
import losses  # noqa: E402
import model  # noqa: E402
from train import predict  # noqa: E402


def load(checkpoint: Path) -> tuple[model.Vden, dict]:
    ck = torch.load(checkpoint, map_location="cpu", weights_only=False)
    cfg_d = dict(ck["config"])
    cfg_d["taps"] = tuple(cfg_d["taps"])
    net = model.Vden(model.VdenConfig(**cfg_d))
    net.load_state_dict(ck["state_dict"])
    net.eval()
    return net, ck


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True, type=Path)
    ap.add_argument("--eval", nargs="+", required=True, help="NAME=DIR")
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    net, ck = load(a.checkpoint)
    t0 = time.time()
    sets = {}
    for spec in a.eval:
        name, _, folder = spec.partition("=")
        rgb, depth = data.load_dataset(Path(folder))
        sets[name] = losses.evaluate(predict(net, rgb), depth)
        print(json.dumps({"set": name, **sets[name]}))
    out = {"data_sha256": ck.get("data_sha256"), "steps": ck.get("step"), "eval_s": time.time() - t0, "sets": sets}
    a.checkpoint.with_suffix(".eval.json").write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
