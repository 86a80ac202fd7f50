"""VDEN: the ViT-based depth estimation network of the paper (section II.A).

Structure (paper eq. 1 and 2, after DPT, Ranftl et al. 2021):

* Patch embedding (eq. 1): the H x W x C image is cut into N_P = HW / P^2 patches of P x P x C,
  each flattened and projected by E (a P x P stride-P convolution is exactly that linear map);
  a learned image-level token x_0 is prepended and a learned position embedding E_pos of
  (N_P + 1) x D is added.
* L ViT encoder layers (Dosovitskiy et al.): pre-norm multi-head self-attention and MLP.
* A decoder reading four encoder layers, each through three stages (eq. 2):
  Input  (N_P + 1) x D -> N_P x D: the image token is folded into every patch token
         (concatenate and project, DPT's "project" readout);
  Arrange N_P x D -> H/P x W/P x D: the tokens are laid back on the patch grid;
  Sample  H/P x W/P x D -> H/r_s x W/r_s x D': a 1x1 projection to D' channels and a
         resampling (transposed convolution up, identity, or strided convolution down) to the
         stage's output ratio r_s. Stage s = 0..3 uses r_s = r * 2^s (r = the finest ratio).
* Residual-convolution-unit fusion blocks combine the four maps from coarse to fine, each
  upsampling x2 (progressive upsampling).
* A depth head: convolutions at H / (r/2) and a final bilinear upsampling to full resolution,
  linear output (relative depth has no fixed offset, so no output ReLU that could die).

The output is *relative depth* (larger = farther, up to an unknown positive scale and shift),
since training uses the scale-and-shift-invariant loss on depth (see train.py).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F


@dataclass(frozen=True)
class VdenConfig:
    """Hyper-parameters of a VDEN network."""

    image_size: int = 128  # H = W, pixels
    patch: int = 16  # P
    layers: int = 4  # L
    dim: int = 192  # D
    heads: int = 3
    mlp_ratio: float = 4.0
    decoder_dim: int = 64  # D'
    ratio: int = 4  # r, the finest decoder output ratio (H/r x W/r)
    taps: tuple[int, ...] = ()  # encoder layers read by the decoder (1-based); default: evenly spaced

    def tap_layers(self) -> list[int]:
        if self.taps:
            return list(self.taps)
        return [max(1, math.ceil(self.layers * (k + 1) / 4)) for k in range(4)]

    def to_dict(self) -> dict:
        d = asdict(self)
        d["taps"] = self.tap_layers()
        return d


PRESETS = {
    # The paper's network (GPU): 384 x 384, P = 16, L = 24, D = 768, D' = 256, r = 2.
    "paper": VdenConfig(image_size=384, patch=16, layers=24, dim=768, heads=12, decoder_dim=256, ratio=2),
    # A CPU-sized network for the twin's 128 x 128 camera (ViT-Tiny width, 4 layers).
    "small": VdenConfig(image_size=128, patch=16, layers=4, dim=192, heads=3, decoder_dim=48, ratio=4),
    # For smoke tests only.
    "tiny": VdenConfig(image_size=32, patch=8, layers=2, dim=32, heads=2, decoder_dim=16, ratio=2),
}


class EncoderLayer(nn.Module):
    """One ViT layer: x + MSA(LN(x)), then x + MLP(LN(x))."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.heads = heads
        self.scale = 1.0 / math.sqrt(dim // heads)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.norm2 = nn.LayerNorm(dim)
        hidden = int(dim * mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, d = x.shape
        h = self.heads
        qkv = self.qkv(self.norm1(x)).reshape(b, n, 3, h, d // h).permute(2, 0, 3, 1, 4)
        q, k, v = qkv[0], qkv[1], qkv[2]
        att = torch.softmax((q @ k.transpose(-2, -1)) * self.scale, dim=-1)
        y = (att @ v).transpose(1, 2).reshape(b, n, d)
        x = x + self.proj(y)
        return x + self.mlp(self.norm2(x))


class Reassemble(nn.Module):
    """The decoder's three stages for one encoder layer (paper eq. 2)."""

    def __init__(self, cfg: VdenConfig, out_ratio: int):
        super().__init__()
        self.grid = cfg.image_size // cfg.patch
        # Input: fold the image-level token into each patch token.
        self.readout = nn.Sequential(nn.Linear(2 * cfg.dim, cfg.dim), nn.GELU())
        # Sample: project to D' and resample from ratio P to out_ratio.
        self.project = nn.Conv2d(cfg.dim, cfg.decoder_dim, 1)
        if out_ratio < cfg.patch:
            f = cfg.patch // out_ratio
            self.resample = nn.ConvTranspose2d(cfg.decoder_dim, cfg.decoder_dim, f, stride=f)
        elif out_ratio == cfg.patch:
            self.resample = nn.Identity()
        else:
            f = out_ratio // cfg.patch
            self.resample = nn.Conv2d(cfg.decoder_dim, cfg.decoder_dim, 3, stride=f, padding=1)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        img, patches = tokens[:, :1], tokens[:, 1:]
        x = self.readout(torch.cat([patches, img.expand_as(patches)], dim=-1))  # Input
        b, n, d = x.shape
        x = x.transpose(1, 2).reshape(b, d, self.grid, self.grid)  # Arrange
        return self.resample(self.project(x))  # Sample


class ResidualConvUnit(nn.Module):
    def __init__(self, ch: int):
        super().__init__()
        self.c1 = nn.Conv2d(ch, ch, 3, padding=1)
        self.c2 = nn.Conv2d(ch, ch, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.c2(F.relu(self.c1(F.relu(x))))


class FusionBlock(nn.Module):
    """Fuses a coarser fused map with this stage's map, then upsamples x2."""

    def __init__(self, ch: int):
        super().__init__()
        self.rcu1 = ResidualConvUnit(ch)
        self.rcu2 = ResidualConvUnit(ch)
        self.out = nn.Conv2d(ch, ch, 1)

    def forward(self, x: torch.Tensor, skip: torch.Tensor | None = None) -> torch.Tensor:
        if skip is not None:
            x = x + self.rcu1(skip)
        x = self.rcu2(x)
        x = F.interpolate(x, scale_factor=2.0, mode="bilinear", align_corners=True)
        return self.out(x)


class Vden(nn.Module):
    """The VDEN network: (B, 3, H, W) normalised RGB -> (B, 1, H, W) relative depth."""

    def __init__(self, cfg: VdenConfig):
        super().__init__()
        if cfg.image_size % cfg.patch:
            raise ValueError(f"image_size {cfg.image_size} is not a multiple of patch {cfg.patch}")
        self.cfg = cfg
        n = (cfg.image_size // cfg.patch) ** 2
        self.embed = nn.Conv2d(3, cfg.dim, cfg.patch, stride=cfg.patch)  # E
        self.image_token = nn.Parameter(torch.zeros(1, 1, cfg.dim))  # x_0
        self.pos = nn.Parameter(torch.randn(1, n + 1, cfg.dim) * 0.02)  # E_pos
        self.layers = nn.ModuleList(EncoderLayer(cfg.dim, cfg.heads, cfg.mlp_ratio) for _ in range(cfg.layers))
        self.taps = cfg.tap_layers()
        ratios = [cfg.ratio * 2**s for s in range(4)]
        self.reassemble = nn.ModuleList(Reassemble(cfg, r) for r in ratios)
        self.fusion = nn.ModuleList(FusionBlock(cfg.decoder_dim) for _ in range(4))
        d = cfg.decoder_dim
        # After the last fusion the map is at H / (r / 2): the head's convolutions run there
        # and a final bilinear upsampling by r / 2 brings the depth to full resolution.
        self.head = nn.Sequential(
            nn.Conv2d(d, d // 2, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(d // 2, 16, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(16, 1, 1),
        )
        self.head_scale = cfg.ratio / 2

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b = x.shape[0]
        t = self.embed(x).flatten(2).transpose(1, 2)
        t = torch.cat([self.image_token.expand(b, -1, -1), t], dim=1) + self.pos
        outs = []
        for layer in self.layers:
            t = layer(t)
            outs.append(t)
        feats = [outs[i - 1] for i in self.taps]
        maps = [r(f) for r, f in zip(self.reassemble, feats)]
        y = self.fusion[3](maps[3])
        for s in (2, 1, 0):
            y = self.fusion[s](y, maps[s])
        y = self.head(y)
        if self.head_scale != 1:
            y = F.interpolate(y, scale_factor=self.head_scale, mode="bilinear", align_corners=True)
        return y


def build(preset: str) -> Vden:
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {sorted(PRESETS)}")
    return Vden(PRESETS[preset])
