"""Train the learned motion segmenter on simulator data and write the packaged weights.

    nice -n 5 python benchmarks/train_segmenter.py                 # the committed weights
    python benchmarks/train_segmenter.py --clips 20 --steps 200    # a quick smoke run

Steps (all seeded):

1. Domain-randomised clips from ``SIM_TRAINING_SEEDS`` (:mod:`flowavoid.learn.datagen`); the
   samples are cached in ``--cache`` (an ``.npz``) keyed by the generator settings and seeds.
2. Training on CPU (:mod:`flowavoid.learn.train`) within ``--budget-s``.
3. ONNX export to ``--out/segmenter.onnx``; the exported graph is checked against torch on
   the validation samples (largest logit difference in the card).
4. Validation on clips from ``SIM_VALIDATION_SEEDS`` (never trained on): mean per-frame IoU
   (J) of the OpenCV-DNN mask at probability 0.5, and pixel precision / recall.
5. ``--out/segmenter.card.json`` (generator settings, seeds, command, commit, training
   history, validation metrics) and the loss curve ``docs/img/segmenter_loss.png``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError) as exc:
        return f"unknown ({exc})"


def _dataset(seeds: range, cache: Path | None, settings) -> dict:  # type: ignore[no-untyped-def]
    from flowavoid.learn.datagen import generate_dataset

    key = json.dumps({"settings": asdict(settings), "seeds": [seeds.start, seeds.stop]}, sort_keys=True)
    if cache is not None and cache.exists():
        with np.load(cache) as z:
            if str(z["key"]) == key:
                print(f"data: cached {cache}", flush=True)
                return {"features": z["features"], "masks": z["masks"]}
    t0 = time.perf_counter()
    done = [0]

    def progress(clip) -> None:  # type: ignore[no-untyped-def]
        done[0] += 1
        if done[0] % 20 == 0:
            print(f"data: {done[0]}/{len(seeds)} clips, {time.perf_counter() - t0:.0f} s", flush=True)

    d = generate_dataset(seeds, settings, on_clip=progress)
    if cache is not None:
        np.savez(cache, features=d["features"], masks=d["masks"], key=key)
    return d


def _validation(n_clips: int, settings) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[no-untyped-def]
    from flowavoid.learn.datagen import generate_clip
    from flowavoid.splits import SIM_VALIDATION_SEEDS

    clips = [generate_clip(s, settings) for s in SIM_VALIDATION_SEEDS[:n_clips]]
    clips = [c for c in clips if len(c.features)]
    return np.concatenate([c.features for c in clips]), np.concatenate([c.masks for c in clips])


def _metrics(model_path: Path, torch_model, feats: np.ndarray, masks: np.ndarray) -> dict:  # type: ignore[no-untyped-def]
    import cv2

    from flowavoid.learn.infer import SegmenterModel, sigmoid
    from flowavoid.learn.train import mask_iou, predict_logits

    net = SegmenterModel(model_path)
    logits = net.logits(feats.astype(np.float32))
    ref = predict_logits(torch_model, feats)
    h, w = masks.shape[1:]
    ious, tp, fp, fn = [], 0, 0, 0
    for lg, truth in zip(logits[:, 0], masks.astype(bool)):
        pred = cv2.resize(sigmoid(lg), (w, h), interpolation=cv2.INTER_LINEAR) > 0.5
        if truth.any():
            ious.append(mask_iou(pred, truth))
        tp += int(np.count_nonzero(pred & truth))
        fp += int(np.count_nonzero(pred & ~truth))
        fn += int(np.count_nonzero(~pred & truth))
    return {"frames": int(len(masks)), "frames_with_objects": len(ious), "mean_iou_J": float(np.mean(ious)),
            "pixel_precision": tp / max(tp + fp, 1), "pixel_recall": tp / max(tp + fn, 1),
            "max_abs_logit_diff_onnx_vs_torch": float(np.abs(logits - ref).max())}


def _plot(history: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot([h["step"] for h in history], [h["loss"] for h in history])
    ax.set_xlabel("step")
    ax.set_ylabel("BCE + Dice (training batches)")
    ax.set_title("segmenter training loss")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    from flowavoid.learn.datagen import DatagenSettings
    from flowavoid.learn.features import FEATURE_CHANNELS, FEATURE_SIZE
    from flowavoid.learn.model import count_parameters, export_onnx
    from flowavoid.learn.train import TrainSettings, train_segmenter

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=int, default=360, help="training clips (seeds 100, 101, ...)")
    ap.add_argument("--val-clips", type=int, default=24, help="validation clips (seeds 1000, 1001, ...)")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--budget-s", type=float, default=1200.0, help="training wall-clock budget")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/flowavoid_segmenter_data.npz"))
    ap.add_argument("--out", type=Path, default=ROOT / "src" / "flowavoid" / "models")
    ap.add_argument("--plot", type=Path, default=ROOT / "docs" / "img" / "segmenter_loss.png")
    args = ap.parse_args(argv)

    gen = DatagenSettings()
    seeds = range(100, 100 + args.clips)
    data = _dataset(seeds, args.cache, gen)
    print(f"data: {data['features'].shape[0]} samples, moving pixels {data['masks'].mean():.3f}", flush=True)
    ts = TrainSettings(seed=args.seed, steps=args.steps, batch=args.batch, time_budget_s=args.budget_s)
    result = train_segmenter(data["features"], data["masks"], ts,
                             on_log=lambda e: print(f"step {e['step']}: loss {e['loss']:.4f} ({e['wall_s']:.0f} s)",
                                                    flush=True))
    onnx_path = export_onnx(result.model, args.out / "segmenter.onnx", len(FEATURE_CHANNELS), FEATURE_SIZE)
    vf, vm = _validation(args.val_clips, gen)
    metrics = _metrics(onnx_path, result.model, vf, vm)
    print("validation (simulator seeds 1000+):", json.dumps(metrics), flush=True)
    card = {
        "model": "segmenter", "file": onnx_path.name, "bytes": onnx_path.stat().st_size,
        "parameters": count_parameters(result.model), "input": {"channels": list(FEATURE_CHANNELS),
                                                                  "size_wh": list(FEATURE_SIZE)},
        "output": "logits (1, 1, h/2, w/2) of independent motion",
        "data": {"generator": asdict(gen), "train_seeds": [seeds.start, seeds.stop - 1],
                 "samples": int(data["features"].shape[0]), "moving_pixel_fraction": float(data["masks"].mean())},
        "validation": {"split": "simulator validation seeds", "seeds": [1000, 1000 + args.val_clips - 1], **metrics},
        "command": "python benchmarks/train_segmenter.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "commit": _commit(), **result.card(),
    }
    (args.out / "segmenter.card.json").write_text(json.dumps(card, indent=2) + "\n", encoding="utf-8")
    _plot(result.history, args.plot)
    print(f"wrote {onnx_path} ({card['bytes']} bytes, {card['parameters']} parameters)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
