"""Seeded training of the segmenter on CPU (torch), with a wall-clock budget.

Loss: binary cross-entropy plus soft Dice on the logits upsampled (bilinear) to the target's
size.  Augmentation (``augment=True``): horizontal mirroring (x channels change sign), a random
zoom (a crop of 55-100 % of the side, resized back: simulator objects are small next to real
footage's), per-sample gains on the residual, flow and photometric channel groups (0.75-1.33:
the per-frame normalisation's own error) and a little Gaussian noise.  Adam with a cosine
learning-rate schedule over the planned steps or the wall-clock budget, whichever ends first
(so a run cut by the budget still ends at a low rate; the history says how many steps ran).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from flowavoid.errors import ShapeError
from flowavoid.learn.features import FEATURE_CHANNELS
from flowavoid.learn.model import build_segmenter, import_torch

__all__ = ["TrainSettings", "TrainResult", "train_segmenter", "augment_batch", "mask_iou", "predict_logits"]

#: Channels whose sign flips when the image is mirrored left-right.
X_CHANNELS = tuple(i for i, n in enumerate(FEATURE_CHANNELS) if n.endswith("_x"))


@dataclass(frozen=True)
class TrainSettings:
    seed: int = 0
    steps: int = 3000
    batch: int = 16
    lr: float = 3e-3
    weight_decay: float = 1e-4
    width: int = 16
    threads: int = 2
    time_budget_s: float = 1200.0
    log_every: int = 50
    augment: bool = False


@dataclass
class TrainResult:
    model: Any
    settings: TrainSettings
    steps_run: int = 0
    wall_s: float = 0.0
    history: list[dict[str, float]] = field(default_factory=list)

    def card(self) -> dict[str, Any]:
        return {"train": asdict(self.settings), "steps_run": self.steps_run, "wall_s": round(self.wall_s, 1),
                "history": self.history}


def _loss(torch: Any, logits: Any, target: Any) -> Any:
    up = torch.nn.functional.interpolate(logits, size=target.shape[-2:], mode="bilinear", align_corners=False)
    bce = torch.nn.functional.binary_cross_entropy_with_logits(up, target)
    p = torch.sigmoid(up)
    inter = (p * target).sum(dim=(1, 2, 3))
    dice = 1.0 - (2 * inter + 1.0) / (p.sum(dim=(1, 2, 3)) + target.sum(dim=(1, 2, 3)) + 1.0)
    return bce + dice.mean()


def _zoom(x: np.ndarray, y: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One sample ``x (C, h, w)``, ``y (1, h, w)``: a random crop of 55-100 % of the side, resized back."""
    import cv2

    _, h, w = x.shape
    f = float(rng.uniform(0.55, 1.0))
    cw, ch = max(8, int(round(w * f))), max(8, int(round(h * f)))
    x0, y0 = int(rng.integers(0, w - cw + 1)), int(rng.integers(0, h - ch + 1))
    crop = np.ascontiguousarray(x[:, y0:y0 + ch, x0:x0 + cw].transpose(1, 2, 0))
    xs = cv2.resize(crop, (w, h), interpolation=cv2.INTER_LINEAR).transpose(2, 0, 1)
    ys = cv2.resize(np.ascontiguousarray(y[0, y0:y0 + ch, x0:x0 + cw]), (w, h), interpolation=cv2.INTER_NEAREST)
    return xs, ys[None]


def augment_batch(x: np.ndarray, y: np.ndarray, rng: np.random.Generator) -> None:
    """In place: zoom (half the samples), channel-group gains, noise (see the module doc)."""
    from flowavoid.learn.features import CLIP

    for i in np.nonzero(rng.random(len(x)) < 0.5)[0]:
        x[i], y[i] = _zoom(x[i], y[i], rng)
    n = len(x)
    for group in ((0, 1, 2), (3, 4), (5, 6)):
        gain = np.exp(rng.uniform(np.log(0.75), np.log(1.33), n)).astype(np.float32)
        x[:, list(group)] *= gain[:, None, None, None]
    x += rng.normal(0.0, 0.05, x.shape).astype(np.float32)
    np.clip(x[:, :5], -CLIP, CLIP, out=x[:, :5])
    np.clip(x[:, 5:], 0.0, CLIP / 2, out=x[:, 5:])


def _batch(torch: Any, features: np.ndarray, masks: np.ndarray, idx: np.ndarray, rng: np.random.Generator,
           augment: bool = False) -> tuple:
    x = features[idx].astype(np.float32)
    y = masks[idx].astype(np.float32)[:, None]
    flip = rng.random(len(idx)) < 0.5
    x[flip] = x[flip][..., ::-1]
    y[flip] = y[flip][..., ::-1]
    for c in X_CHANNELS:
        x[flip, c] *= -1.0
    if augment:
        augment_batch(x, y, rng)
    return torch.from_numpy(np.ascontiguousarray(x)), torch.from_numpy(np.ascontiguousarray(y))


def train_segmenter(features: np.ndarray, masks: np.ndarray, settings: TrainSettings = TrainSettings(), *,
                    on_log: Any = None) -> TrainResult:
    """Train a fresh network on ``features (N, C, h, w)`` and ``masks (N, h, w)`` (1 = moving)."""
    torch = import_torch()
    if features.ndim != 4 or masks.shape != (features.shape[0],) + features.shape[2:]:
        raise ShapeError(f"train_segmenter: expected features (N, C, h, w) and masks (N, h, w), "
                         f"got {features.shape} and {masks.shape}")
    torch.manual_seed(settings.seed)
    torch.set_num_threads(settings.threads)
    rng = np.random.default_rng(settings.seed)
    model = build_segmenter(features.shape[1], width=settings.width)
    opt = torch.optim.AdamW(model.parameters(), lr=settings.lr, weight_decay=settings.weight_decay)
    result = TrainResult(model, settings)
    t0 = time.perf_counter()
    running = []
    model.train()
    for step in range(settings.steps):
        # Cosine decay over the planned steps or the time budget, whichever ends first.
        progress = min(1.0, max(step / settings.steps, (time.perf_counter() - t0) / settings.time_budget_s))
        for g in opt.param_groups:
            g["lr"] = settings.lr * 0.5 * (1 + math.cos(math.pi * progress))
        x, y = _batch(torch, features, masks, rng.integers(0, len(features), settings.batch), rng, settings.augment)
        loss = _loss(torch, model(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        running.append(loss.item())
        result.steps_run = step + 1
        if (step + 1) % settings.log_every == 0:
            entry = {"step": step + 1, "loss": float(np.mean(running)), "wall_s": time.perf_counter() - t0}
            result.history.append(entry)
            running = []
            if on_log is not None:
                on_log(entry)
        if time.perf_counter() - t0 > settings.time_budget_s:
            break
    result.wall_s = time.perf_counter() - t0
    model.eval()
    return result


def predict_logits(model: Any, features: np.ndarray, batch: int = 32) -> np.ndarray:
    """Logits ``(N, 1, h/2, w/2)`` float32 of a torch model (eval mode, no gradients)."""
    torch = import_torch()
    out = []
    with torch.no_grad():
        for i in range(0, len(features), batch):
            out.append(model(torch.from_numpy(features[i:i + batch].astype(np.float32))).numpy())
    return np.concatenate(out) if out else np.zeros((0, 1) + tuple(s // 2 for s in features.shape[2:]), np.float32)


def mask_iou(pred: np.ndarray, truth: np.ndarray) -> float:
    """Intersection over union of two boolean arrays (1.0 when both are empty)."""
    union = np.count_nonzero(pred | truth)
    return 1.0 if union == 0 else float(np.count_nonzero(pred & truth)) / union
