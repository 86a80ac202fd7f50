"""Smoke test of the VDEN tool on a tiny synthetic dataset in the `endotwin render` layout.

    python -m unittest tools/vden/test_smoke.py

Skips where PyTorch is not installed. Checks that training runs and lowers the loss, that the
evaluation and the ONNX export work, that ONNX Runtime (if installed) matches PyTorch, that
recover.py rebuilds the network from the ONNX model and fine-tuning from it runs, and that the
far-field loss term is zero for a perfect prediction.
"""

from __future__ import annotations

import json
import sys
import tempfile
import unittest
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

try:
    import numpy as np
    import torch  # noqa: F401

    HAVE_TORCH = True
except ImportError:
    HAVE_TORCH = False


def write_dataset(folder: Path, frames: int, size: int, seed: int) -> None:
    """A synthetic lumen: depth grows towards a random dark centre; intensity ~ 1 / depth^2."""
    from PIL import Image

    rng = np.random.default_rng(seed)
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    lines = []
    yy, xx = np.mgrid[0:size, 0:size] + 0.5
    for i in range(frames):
        cx, cy = rng.uniform(0.3, 0.7, size=2) * size
        r = np.hypot(xx - cx, yy - cy) / size
        depth = 0.02 + 0.15 * np.exp(-8.0 * r)
        light = np.clip(0.0004 / depth**2, 0, 1)
        rgb = (np.stack([light * 230, light * 150, light * 140], axis=-1) + rng.normal(0, 2, (size, size, 3))).clip(0, 255).astype(np.uint8)
        Image.fromarray(rgb).save(folder / "rgb" / f"{i:05d}.png")
        Image.fromarray(np.round(depth / 1e-4).astype(np.uint16)).save(folder / "depth" / f"{i:05d}.png")
        lines.append(json.dumps({"index": i, "rgb": f"rgb/{i:05d}.png", "depth": f"depth/{i:05d}.png", "depth_unit_m": 1e-4, "depth_kind": "ray_distance"}))
    (folder / "frames.jsonl").write_text("\n".join(lines) + "\n")


@unittest.skipUnless(HAVE_TORCH, "PyTorch is not installed")
class SmokeTest(unittest.TestCase):
    def test_train_eval_export(self) -> None:
        import data
        import export
        import train

        with tempfile.TemporaryDirectory() as tmp:
            t = Path(tmp)
            write_dataset(t / "train", 16, 32, 0)
            write_dataset(t / "eval", 4, 32, 1)
            rgb, depth = data.load_dataset(t / "train")
            self.assertEqual(rgb.shape, (16, 32, 32, 3))
            self.assertTrue(np.all(np.isfinite(depth)))
            ck, log = t / "ck.pt", t / "train.log"
            rc = train.main(["--data", str(t / "train"), "--eval", f"syn={t / 'eval'}", "--preset", "tiny", "--steps", "40", "--batch", "4", "--out", str(ck), "--log", str(log), "--log-every", "5"])
            self.assertEqual(rc, 0)
            steps = [json.loads(line) for line in log.read_text().splitlines() if '"step"' in line and '"event": "step"' in line]
            self.assertLess(np.mean([s["loss"] for s in steps[-3:]]), np.mean([s["loss"] for s in steps[:2]]), "training must lower the loss")
            ev = json.loads(ck.with_suffix(".eval.json").read_text())
            for k in ("abs_rel", "delta_1_25", "deep_iou"):
                self.assertTrue(np.isfinite(ev["sets"]["syn"][k]))
            onnx_path = t / "vden-tiny.onnx"
            self.assertEqual(export.main(["--checkpoint", str(ck), "--out", str(onnx_path), "--train-log", str(log)]), 0)
            card = json.loads(onnx_path.with_suffix(".json").read_text())
            self.assertEqual(card["input"]["shape"], [1, 3, 32, 32])
            self.assertEqual(card["output"]["meaning"], "relative_depth")
            self.assertEqual(card["training"]["data_sha256"], data.hash_datasets([t / "train"]))
            try:
                import onnxruntime as ort
            except ImportError:
                return
            x = data.normalise(rgb[:1])
            y = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"]).run(None, {"image": x})[0]
            net, _ = export.export(ck, t / "again.onnx")
            with torch.no_grad():
                yt = net(torch.from_numpy(x)).numpy()
            self.assertLess(float(np.abs(y - yt).max()), 1e-4)
            # recover.py rebuilds the PyTorch network from the ONNX initializers, and fine-tuning
            # from it with the far-field term runs and keeps the history of both stages.
            import recover

            rec = t / "recovered.pt"
            self.assertEqual(recover.main(["--onnx", str(onnx_path), "--preset", "tiny", "--out", str(rec)]), 0)
            net2, _ = recover.recover(onnx_path, "tiny")
            with torch.no_grad():
                self.assertLess(float((net2(torch.from_numpy(x)) - torch.from_numpy(yt)).abs().max()), 1e-4)
            ck2, log2 = t / "ft.pt", t / "ft.log"
            rc = train.main(["--data", str(t / "train"), "--eval", f"syn={t / 'eval'}", "--preset", "tiny", "--steps", "10", "--batch", "4", "--init", str(rec), "--far-weight", "1.0", "--eval-every", "5", "--out", str(ck2), "--log", str(log2)])
            self.assertEqual(rc, 0)
            ft = torch.load(ck2, weights_only=False)
            self.assertEqual(len(ft["stages"]), 2)
            self.assertEqual(ft["init_steps"], 40)
            self.assertIn("far-field", ft["loss"])
            evals = [json.loads(line) for line in log2.read_text().splitlines() if '"event": "eval"' in line]
            self.assertEqual([e["step"] for e in evals], [5, 10])

    def test_far_field_loss(self) -> None:
        import losses

        rng = np.random.default_rng(0)
        d = torch.from_numpy(rng.uniform(0.02, 0.1, (2, 16, 16)).astype(np.float32))
        mask = torch.ones_like(d, dtype=torch.bool)
        mask[:, 0, :] = False
        # Any positive affine map of the truth is a perfect prediction: the L1 part is zero and the
        # cross-entropy is lower than for the truth's negative (the deep mask inverted).
        good = losses.far_field_loss(3.0 * d + 1.0, d, mask, bce_weight=0.0)
        self.assertLess(float(good), 1e-4)
        right = losses.far_field_loss(3.0 * d + 1.0, d, mask)
        wrong = losses.far_field_loss(-d, d, mask)
        self.assertLess(float(right), float(wrong))
        pred = (-d).clone().requires_grad_(True)
        losses.far_field_loss(pred, d, mask).backward()
        self.assertTrue(torch.isfinite(pred.grad).all())
        self.assertEqual(float(pred.grad[:, 0, :].abs().sum()), 0.0, "masked pixels get no gradient")


if __name__ == "__main__":
    unittest.main()
