"""Scale-and-shift-invariant trimmed loss (Ranftl et al., MiDaS, 2020) and evaluation metrics."""

from __future__ import annotations

import numpy as np
import torch


def normalise_target(target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Per image, (d - median) / mean |d - median| over the mask (MiDaS's scale-free target)."""
    out = torch.zeros_like(target)
    for i in range(target.shape[0]):
        v = target[i][mask[i]]
        med = v.median()
        mad = (v - med).abs().mean().clamp(min=1e-6)
        out[i] = (target[i] - med) / mad
    return out


def normalise_pred(pred: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Per image, (p - median) / mean |p - median| over the mask: the scale is positive by
    construction, so the network learns depth (larger = farther), never its negative."""
    out = torch.zeros_like(pred)
    for i in range(pred.shape[0]):
        v = pred[i][mask[i]]
        med = v.median()
        mad = (v - med).abs().mean().clamp(min=1e-6)
        out[i] = (pred[i] - med) / mad
    return out


def ssi_trimmed_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, trim: float = 0.2) -> torch.Tensor:
    """MiDaS's L_ssitrim: prediction and target each aligned for scale and shift by their median
    and mean absolute deviation, then the mean absolute residual with the largest `trim`
    fraction per image discarded. pred, target [B, H, W]; mask bool [B, H, W]."""
    tn = normalise_target(target, mask)
    pn = normalise_pred(pred, mask)
    losses = []
    for i in range(pred.shape[0]):
        r = (pn[i] - tn[i]).abs()[mask[i]]
        keep = max(1, int(round((1.0 - trim) * r.numel())))
        losses.append(torch.sort(r).values[:keep].mean())
    return torch.stack(losses).mean()


def gradient_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, scales: int = 3) -> torch.Tensor:
    """MiDaS's multi-scale gradient-matching term on the aligned residual."""
    r = normalise_pred(pred, mask) - normalise_target(target, mask)
    m = mask.float()
    total = pred.new_zeros(())
    for k in range(scales):
        step = 2**k
        rr, mm = r[:, ::step, ::step], m[:, ::step, ::step]
        gx = (rr[:, :, 1:] - rr[:, :, :-1]).abs() * mm[:, :, 1:] * mm[:, :, :-1]
        gy = (rr[:, 1:, :] - rr[:, :-1, :]).abs() * mm[:, 1:, :] * mm[:, :-1, :]
        total = total + (gx.sum() + gy.sum()) / mm.sum().clamp(min=1.0)
    return total / scales


def evaluate(pred: np.ndarray, depth: np.ndarray, deep_fraction: float = 0.05) -> dict:
    """Metrics over images: AbsRel and delta < 1.25 after least-squares scale-and-shift alignment
    to metric depth, and the deep-region IoU (deepest `deep_fraction` of pixels, estimated vs
    true). pred, depth [N, H, W]; depth NaN = no surface."""
    absrel, delta, iou = [], [], []
    for p, d in zip(pred, depth):
        m = np.isfinite(d) & (d > 0)
        pv, dv = p[m].astype(np.float64), d[m].astype(np.float64)
        a = np.vstack([pv, np.ones_like(pv)]).T
        (s, t), *_ = np.linalg.lstsq(a, dv, rcond=None)
        al = np.maximum(s * pv + t, 1e-6)
        absrel.append(float(np.mean(np.abs(al - dv) / dv)))
        delta.append(float(np.mean(np.maximum(al / dv, dv / al) < 1.25)))
        k = max(1, int(np.ceil(deep_fraction * dv.size - 1e-9)))
        te = np.sort(pv)[-k]
        tt = np.sort(dv)[-k]
        de, dt = pv >= te, dv >= tt
        iou.append(float((de & dt).sum() / max(1, (de | dt).sum())))
    return {"abs_rel": float(np.mean(absrel)), "delta_1_25": float(np.mean(delta)), "deep_iou": float(np.mean(iou)), "frames": len(absrel)}
