"""Scale-and-shift-invariant trimmed loss (Ranftl et al., MiDaS, 2020), a far-field term aimed at the
deep-region IoU (`far_field_loss`), and the evaluation metrics."""

from __future__ import annotations

import numpy as np
import torch


def normalise(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Per image, (x - median) / mean |x - median| over the mask (MiDaS's scale-free alignment).
    The same for the target and the prediction: the scale is positive by construction, so the
    network learns depth (larger = farther), never its negative."""
    out = torch.zeros_like(x)
    for i in range(x.shape[0]):
        v = x[i][mask[i]]
        med = v.median()
        mad = (v - med).abs().mean().clamp(min=1e-6)
        out[i] = (x[i] - med) / mad
    return out


def ssi_trimmed_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, trim: float = 0.2) -> torch.Tensor:
    """MiDaS's L_ssitrim: prediction and target each aligned for scale and shift by their median
    and mean absolute deviation, then the mean absolute residual with the largest `trim`
    fraction per image discarded. pred, target [B, H, W]; mask bool [B, H, W]."""
    tn = normalise(target, mask)
    pn = normalise(pred, mask)
    losses = []
    for i in range(pred.shape[0]):
        r = (pn[i] - tn[i]).abs()[mask[i]]
        keep = max(1, int(round((1.0 - trim) * r.numel())))
        losses.append(torch.sort(r).values[:keep].mean())
    return torch.stack(losses).mean()


def gradient_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, scales: int = 3) -> torch.Tensor:
    """MiDaS's multi-scale gradient-matching term on the aligned residual."""
    r = normalise(pred, mask) - normalise(target, mask)
    m = mask.float()
    total = pred.new_zeros(())
    for k in range(scales):
        step = 2**k
        rr, mm = r[:, ::step, ::step], m[:, ::step, ::step]
        gx = (rr[:, :, 1:] - rr[:, :, :-1]).abs() * mm[:, :, 1:] * mm[:, :, :-1]
        gy = (rr[:, 1:, :] - rr[:, :-1, :]).abs() * mm[:, 1:, :] * mm[:, :-1, :]
        total = total + (gx.sum() + gy.sum()) / mm.sum().clamp(min=1.0)
    return total / scales


def far_field_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, fraction: float = 0.10, deep_fraction: float = 0.05, tau: float = 0.1, bce_weight: float = 0.5) -> torch.Tensor:
    """The far-field term, aimed at the deep-region IoU that the navigation uses (the lumen
    centre is the deepest ~5 % of the image).

    Two parts, on the prediction and target aligned as in `ssi_trimmed_loss` (median / mean
    absolute deviation, so the scale is positive and the units are comparable):

    * an UNTRIMMED mean absolute residual over the pixels in the true deepest `fraction` or the
      predicted deepest `fraction` (the set taken on the detached prediction). The trimmed SSI
      loss discards the largest residuals, which sit mostly in the far field, exactly where the
      deep mask is decided; this term puts them back, on both the misses (true-deep pixels
      predicted too near) and the false alarms (near pixels predicted too far);
    * a soft deep-mask cross-entropy: with k = ceil(deep_fraction * n) and p_k, t_k the k-th
      largest aligned prediction and target, the logit (p - p_k) / tau is pushed towards the
      label t >= t_k by binary cross-entropy. p_k is the prediction's own quantile (detached),
      so the term asks for the pixels above the predicted threshold to be the true deepest
      ones, which is what the metric (estimated vs true deepest 5 %, by rank) measures. Each
      class is weighted to half the image's term (the deep class is only 5 % of the pixels).

    pred, target [B, H, W]; mask bool [B, H, W]. Returns far L1 + bce_weight x BCE."""
    tn = normalise(target, mask)
    pn = normalise(pred, mask)
    total = pred.new_zeros(())
    for i in range(pred.shape[0]):
        p, t = pn[i][mask[i]], tn[i][mask[i]]
        n = p.numel()
        kf = max(1, int(round(fraction * n)))
        pd = p.detach()
        far = (t >= torch.topk(t, kf).values[-1]) | (pd >= torch.topk(pd, kf).values[-1])
        term = (p - t).abs()[far].mean()
        if bce_weight > 0:
            k = max(1, int(np.ceil(deep_fraction * n - 1e-9)))
            label = (t >= torch.topk(t, k).values[-1]).float()
            logit = (p - torch.topk(pd, k).values[-1]) / tau
            bce = torch.nn.functional.binary_cross_entropy_with_logits(logit, label, reduction="none")
            pos = label.sum().clamp(min=1.0)
            neg = (1.0 - label).sum().clamp(min=1.0)
            term = term + bce_weight * 0.5 * ((bce * label).sum() / pos + (bce * (1.0 - label)).sum() / neg)
        total = total + term
    return total / pred.shape[0]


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
