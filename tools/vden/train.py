"""Trains VDEN on `endotwin render` datasets with the scale-and-shift-invariant trimmed loss.

    python tools/vden/train.py --data D1 D2 ... --eval NAME=DIR ... --out CKPT.pt --log LOG

Seeded (torch, numpy and the batch order); logs every `--log-every` steps to --log; saves the
checkpoint every 250 steps and at the end, then evaluates on each --eval set and writes
`<out>.eval.json`. With `--eval-every N` it also evaluates every N steps (logged as
"eval" events with their step; the held-out sets are only logged, never trained on).

`--init CKPT` fine-tunes from a checkpoint (e.g. one recovered from the shipped ONNX model by
recover.py) instead of a fresh network; `--far-weight W` adds W x losses.far_field_loss, the
term aimed at the deep-region IoU.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import data  # noqa: E402
import losses  # noqa: E402
import model  # noqa: E402


def predict(net: model.Vden, rgb: np.ndarray, batch: int = 32) -> np.ndarray:
    net.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(rgb), batch):
            x = torch.from_numpy(data.normalise(rgb[i : i + batch]))
            out.append(net(x)[:, 0].numpy())
    return np.concatenate(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", nargs="+", required=True, type=Path, help="training dataset folders")
    ap.add_argument("--eval", nargs="*", default=[], help="held-out sets as NAME=DIR")
    ap.add_argument("--preset", default="small", choices=sorted(model.PRESETS))
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--lr", type=float, default=5e-4)
    ap.add_argument("--trim", type=float, default=0.05, help="fraction of the largest residuals the loss discards per image")
    ap.add_argument("--grad-weight", type=float, default=0.5, help="weight of the gradient-matching term")
    ap.add_argument("--far-weight", type=float, default=0.0, help="weight of the far-field term (losses.far_field_loss); 0 = off")
    ap.add_argument("--far-fraction", type=float, default=0.10, help="far-field term: the true / predicted deepest fraction of pixels it weights")
    ap.add_argument("--bce-weight", type=float, default=0.5, help="far-field term: weight of its soft deep-mask cross-entropy")
    ap.add_argument("--tau", type=float, default=0.1, help="far-field term: temperature of the soft deep mask (aligned-depth units)")
    ap.add_argument("--init", type=Path, help="checkpoint to fine-tune from (its config must match --preset)")
    ap.add_argument("--warmup", type=int, default=100, help="linear learning-rate warm-up steps (at most steps / 10)")
    ap.add_argument("--eval-every", type=int, default=0, help="also evaluate on the --eval sets every N steps (0 = only at the end)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--log", required=True, type=Path)
    ap.add_argument("--log-every", type=int, default=25)
    a = ap.parse_args(argv)

    torch.manual_seed(a.seed)
    np.random.seed(a.seed)
    torch.set_num_threads(a.threads)
    rng = np.random.default_rng(a.seed)
    cfg = model.PRESETS[a.preset]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.log.parent.mkdir(parents=True, exist_ok=True)
    log = open(a.log, "w")

    def say(msg: str) -> None:
        log.write(msg + "\n")
        log.flush()

    t0 = time.time()
    rgb, depth = data.load_many(a.data)
    if rgb.shape[1] != cfg.image_size or rgb.shape[2] != cfg.image_size:
        raise SystemExit(f"{a.data[0]}: images are {rgb.shape[2]}x{rgb.shape[1]}, preset {a.preset} needs {cfg.image_size}x{cfg.image_size}")
    data_hash = data.hash_datasets(a.data)
    say(json.dumps({"event": "start", "argv": sys.argv, "frames": len(rgb), "data_sha256": data_hash, "config": cfg.to_dict(), "load_s": time.time() - t0}))

    net = model.Vden(cfg)
    init_step = 0
    if a.init:
        ck0 = torch.load(a.init, map_location="cpu", weights_only=False)
        if ck0["config"] != cfg.to_dict():
            raise SystemExit(f"{a.init}: config {ck0['config']} differs from preset {a.preset}'s {cfg.to_dict()}")
        net.load_state_dict(ck0["state_dict"])
        init_step = int(ck0.get("step", 0))
        say(json.dumps({"event": "init", "checkpoint": str(a.init), "step": init_step, "data_sha256": ck0.get("data_sha256"), "recovered_from": ck0.get("recovered_from")}))
    evals = []
    for spec in a.eval:
        name, _, folder = spec.partition("=")
        evals.append((name, *data.load_dataset(Path(folder))))

    def run_eval(step: int) -> dict:
        res = {}
        for name, erg, edp in evals:
            res[name] = losses.evaluate(predict(net, erg), edp)
            say(json.dumps({"event": "eval", "step": step, "set": name, **res[name]}))
        return res

    opt = torch.optim.Adam(net.parameters(), lr=a.lr)
    warm = min(a.warmup, a.steps // 10)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: min(1.0, (s + 1) / max(1, warm)) * 0.5 * (1 + math.cos(math.pi * min(s, a.steps) / a.steps)))
    loss_desc = f"scale-and-shift-invariant trimmed absolute error (Ranftl et al. 2020, trim {a.trim}) + {a.grad_weight} x multi-scale gradient matching"
    if a.far_weight > 0:
        loss_desc += (f" + {a.far_weight} x far-field term (losses.far_field_loss: untrimmed L1 on the true or predicted deepest {a.far_fraction:.0%}"
                      f" + {a.bce_weight} x soft deep-mask cross-entropy on the deepest 5 %, tau {a.tau})")
    # The training history, oldest first: the init checkpoint's stages (or one entry for it), then this run.
    stages = []
    if a.init:
        stages = list(ck0.get("stages") or [{k: ck0.get(k) for k in ("step", "data_sha256", "loss", "argv", "recovered_from")}])
    stages.append({"step": a.steps, "data_sha256": data_hash, "loss": loss_desc, "argv": sys.argv, "lr": a.lr})
    order = rng.permutation(len(rgb))
    pos = 0
    run = 0.0
    for step in range(1, a.steps + 1):
        net.train()
        if pos + a.batch > len(order):
            order, pos = rng.permutation(len(rgb)), 0
        idx = np.sort(order[pos : pos + a.batch])
        pos += a.batch
        x = data.normalise(rgb[idx])
        d = depth[idx].copy()
        # Augment: flips (the camera's roll is random anyway) and a brightness gain.
        if rng.random() < 0.5:
            x, d = x[:, :, :, ::-1], d[:, :, ::-1]
        if rng.random() < 0.5:
            x, d = x[:, :, ::-1, :], d[:, ::-1, :]
        gain = rng.uniform(0.8, 1.25, size=(len(idx), 1, 1, 1)).astype(np.float32)
        x = (x * 0.5 + 0.5) * gain * 2.0 - 1.0
        xt = torch.from_numpy(np.ascontiguousarray(x))
        dt = torch.from_numpy(np.ascontiguousarray(d))
        mask = torch.isfinite(dt)
        dt = torch.nan_to_num(dt, nan=0.0)
        pred = net(xt)[:, 0]
        loss = losses.ssi_trimmed_loss(pred, dt, mask, trim=a.trim)
        if a.grad_weight > 0:
            loss = loss + a.grad_weight * losses.gradient_loss(pred, dt, mask)
        if a.far_weight > 0:
            loss = loss + a.far_weight * losses.far_field_loss(pred, dt, mask, fraction=a.far_fraction, tau=a.tau, bce_weight=a.bce_weight)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        sched.step()
        run = loss.item() if step == 1 else 0.95 * run + 0.05 * loss.item()
        if step % a.log_every == 0 or step == a.steps:
            say(json.dumps({"event": "step", "step": step, "loss": loss.item(), "loss_ema": run, "lr": sched.get_last_lr()[0], "elapsed_s": time.time() - t0}))
        if step % 250 == 0 or step == a.steps:
            torch.save({"config": cfg.to_dict(), "preset": a.preset, "state_dict": net.state_dict(), "step": step, "init_steps": init_step, "init": str(a.init) if a.init else None, "loss": loss_desc, "stages": stages, "data_sha256": data_hash, "argv": sys.argv}, a.out)
        if a.eval_every and step % a.eval_every == 0 and step < a.steps:
            run_eval(step)

    results = run_eval(a.steps)
    with open(a.out.with_suffix(".eval.json"), "w") as f:
        json.dump({"data_sha256": data_hash, "steps": a.steps, "init_steps": init_step, "train_s": time.time() - t0, "sets": results}, f, indent=2)
    say(json.dumps({"event": "done", "elapsed_s": time.time() - t0}))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    raise SystemExit(main())
