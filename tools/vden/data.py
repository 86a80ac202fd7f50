"""Reads datasets written by `endotwin render` (see sim/src/dataset.rs).

Layout of one dataset folder: `rgb/NNNNN.png` (RGB8), `depth/NNNNN.png` (16-bit ray distance
in units of `depth_unit_m`, 0 = no surface) and `frames.jsonl` (one JSON object per frame).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
from PIL import Image

# Input normalisation (also written to the model card): x = (rgb / 255 - MEAN) / STD.
MEAN = (0.5, 0.5, 0.5)
STD = (0.5, 0.5, 0.5)


def read_frames(folder: Path) -> list[dict]:
    path = Path(folder) / "frames.jsonl"
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def load_dataset(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """Returns (rgb uint8 [N, H, W, 3], depth float32 [N, H, W] in metres, NaN = no surface)."""
    folder = Path(folder)
    frames = read_frames(folder)
    rgbs, depths = [], []
    for fr in frames:
        rgb = np.asarray(Image.open(folder / fr["rgb"]).convert("RGB"), dtype=np.uint8)
        raw = np.asarray(Image.open(folder / fr["depth"]), dtype=np.float32)
        if raw.shape != rgb.shape[:2]:
            raise ValueError(f"{folder / fr['depth']}: shape {raw.shape} differs from the image's {rgb.shape[:2]}")
        d = raw * float(fr["depth_unit_m"])
        d[raw == 0] = np.nan
        rgbs.append(rgb)
        depths.append(d)
    if not rgbs:
        raise ValueError(f"{folder / 'frames.jsonl'}: no frames")
    return np.stack(rgbs), np.stack(depths)


def load_many(folders: list[Path]) -> tuple[np.ndarray, np.ndarray]:
    parts = [load_dataset(f) for f in folders]
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def normalise(rgb: np.ndarray) -> np.ndarray:
    """uint8 [N, H, W, 3] -> float32 [N, 3, H, W], the network's input."""
    x = rgb.astype(np.float32) / 255.0
    x = (x - np.array(MEAN, dtype=np.float32)) / np.array(STD, dtype=np.float32)
    return np.ascontiguousarray(x.transpose(0, 3, 1, 2))


def hash_datasets(folders: list[Path]) -> str:
    """SHA-256 over every file of the datasets (sorted relative paths and contents)."""
    h = hashlib.sha256()
    for folder in sorted(Path(f) for f in folders):
        for p in sorted(q for q in folder.rglob("*") if q.is_file() and q.name != "summary.json"):
            h.update(str(p.relative_to(folder.parent)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()
