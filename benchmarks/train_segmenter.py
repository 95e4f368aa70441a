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


#: Generator variants a data part can use: the first round's settings and the richer ones
#: (every camera-motion kind, image-space distractors: water, sway, shadows; nearer, larger movers).
VARIANTS = ("base", "rich")


def generator_settings(variant: str):  # type: ignore[no-untyped-def]
    from flowavoid.learn.datagen import ALL_CAMERA_MOTIONS, DatagenSettings

    if variant == "base":
        return DatagenSettings()
    if variant == "rich":
        # Movers nearer and larger than the base's (DAVIS objects cover ~5-30 % of the frame, the
        # base's a median 2 %), every camera-motion kind, distractors.
        return DatagenSettings(camera_motions=ALL_CAMERA_MOTIONS, distractor_prob=0.5, mover_size_m=(0.4, 2.5),
                               mover_distance_m=(1.0, 6.0))
    raise SystemExit(f"unknown generator variant {variant!r}; expected one of {VARIANTS}")


def parse_part(text: str) -> tuple[range, str]:
    """``"100-459"`` or ``"460-859:rich"`` -> (seeds, variant)."""
    seeds, _, variant = text.partition(":")
    a, _, b = seeds.partition("-")
    return range(int(a), int(b or a) + 1), variant or "base"


def _dataset(seeds: range, cache: Path | None, settings) -> dict:  # type: ignore[no-untyped-def]
    from flowavoid.learn.datagen import generate_dataset

    key = json.dumps({"settings": asdict(settings), "seeds": [seeds.start, seeds.stop]}, sort_keys=True)
    if cache is not None and cache.exists():
        with np.load(cache) as z:
            if str(z["key"]) == key:
                print(f"data: cached {cache}", flush=True)
                return {"features": z["features"], "masks": z["masks"]}
        print(f"data: {cache} holds other settings or seeds; regenerating", flush=True)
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


def load_parts(parts: list[str], cache_dir: Path | None) -> tuple[dict, list[dict]]:
    """Every part's samples (cached per part), concatenated; and the parts as the card lists them."""
    feats, masks, card = [], [], []
    for text in parts:
        seeds, variant = parse_part(text)
        gen = generator_settings(variant)
        cache = None if cache_dir is None else cache_dir / f"flowavoid_segmenter_{variant}_{seeds.start}-{seeds.stop - 1}.npz"
        d = _dataset(seeds, cache, gen)
        feats.append(d["features"])
        masks.append(d["masks"])
        card.append({"seeds": [seeds.start, seeds.stop - 1], "variant": variant, "generator": asdict(gen),
                     "samples": int(len(d["masks"])), "moving_pixel_fraction": float(d["masks"].mean())})
    if len(feats) == 1:
        return {"features": feats[0], "masks": masks[0]}, card
    return {"features": np.concatenate(feats), "masks": np.concatenate(masks)}, card


def _validation(n_clips: int, settings, cache: Path | None = None) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[no-untyped-def]
    """Samples of ``SIM_VALIDATION_SEEDS[:n_clips]`` (never trained on), cached like the training parts."""
    from flowavoid.learn.datagen import generate_clip
    from flowavoid.splits import SIM_VALIDATION_SEEDS

    key = json.dumps({"settings": asdict(settings), "validation_seeds": n_clips}, sort_keys=True)
    if cache is not None and cache.exists():
        with np.load(cache) as z:
            if str(z["key"]) == key:
                return z["features"], z["masks"]
    clips = [generate_clip(s, settings) for s in SIM_VALIDATION_SEEDS[:n_clips]]
    clips = [c for c in clips if len(c.features)]
    feats, masks = np.concatenate([c.features for c in clips]), np.concatenate([c.masks for c in clips])
    if cache is not None:
        np.savez(cache, features=feats, masks=masks, key=key)
    return feats, masks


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


def _validation_data(n_clips: int, cache_dir: Path | None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Validation samples per generator variant, made before training (so that a later failure of the
    simulator or pipeline cannot lose a finished run)."""
    out = {}
    for variant in VARIANTS:
        cache = None if cache_dir is None else cache_dir / f"flowavoid_segmenter_val_{variant}_1000-{999 + n_clips}.npz"
        out[variant] = _validation(n_clips, generator_settings(variant), cache)
        print(f"validation data ({variant}): {len(out[variant][1])} samples", flush=True)
    return out


def _validation_sets(data: dict, result, onnx_path: Path) -> dict:  # type: ignore[no-untyped-def]
    out = {}
    for variant, (vf, vm) in data.items():
        metrics = _metrics(onnx_path, result.model, vf, vm)
        print(f"validation (simulator validation seeds, {variant} generator):", json.dumps(metrics), flush=True)
        out[variant] = {"split": "simulator validation seeds", "generator_variant": variant, **metrics}
    return out


def _args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", action="append", default=None,
                    help="training data: seeds A-B with a generator variant (base or rich), e.g. 460-859:rich; "
                         "repeat for several parts (default 100-459:base)")
    ap.add_argument("--val-clips", type=int, default=24, help="validation clips (seeds 1000, 1001, ...)")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--width", type=int, default=16, help="the network's first-stage channels (16: ~390k parameters)")
    ap.add_argument("--budget-s", type=float, default=1200.0, help="training wall-clock budget")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--augment", action="store_true", help="zoom, channel gains and noise besides mirroring")
    ap.add_argument("--cache-dir", type=Path, default=Path("/tmp"), help="one .npz per data part")
    ap.add_argument("--gen-only", action="store_true", help="generate (and cache) the data parts, do not train")
    ap.add_argument("--out", type=Path, default=ROOT / "src" / "flowavoid" / "models")
    ap.add_argument("--plot", type=Path, default=ROOT / "docs" / "img" / "segmenter_loss.png")
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    from flowavoid.learn.features import FEATURE_CHANNELS, FEATURE_SIZE
    from flowavoid.learn.model import count_parameters, export_onnx
    from flowavoid.learn.train import TrainSettings, train_segmenter

    args = _args(argv)
    data, parts = load_parts(args.part or ["100-459:base"], args.cache_dir)
    print(f"data: {data['features'].shape[0]} samples, moving pixels {data['masks'].mean():.3f}", flush=True)
    val_data = _validation_data(args.val_clips, args.cache_dir)
    if args.gen_only:
        return 0
    ts = TrainSettings(seed=args.seed, steps=args.steps, batch=args.batch, time_budget_s=args.budget_s,
                       threads=args.threads, augment=args.augment, width=args.width)
    result = train_segmenter(data["features"], data["masks"], ts,
                             on_log=lambda e: print(f"step {e['step']}: loss {e['loss']:.4f} ({e['wall_s']:.0f} s)",
                                                    flush=True))
    del data
    onnx_path = export_onnx(result.model, args.out / "segmenter.onnx", len(FEATURE_CHANNELS), FEATURE_SIZE)
    validation = _validation_sets(val_data, result, onnx_path)
    for v in validation.values():
        v["seeds"] = [1000, 999 + args.val_clips]
    card = {
        "model": "segmenter", "file": onnx_path.name, "bytes": onnx_path.stat().st_size,
        "parameters": count_parameters(result.model), "input": {"channels": list(FEATURE_CHANNELS),
                                                                  "size_wh": list(FEATURE_SIZE)},
        "output": "logits (1, 1, h/2, w/2) of independent motion",
        "data": {"parts": parts, "samples": int(sum(p["samples"] for p in parts))},
        "validation": validation["base"], "validation_by_generator": validation,
        "command": "python benchmarks/train_segmenter.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "commit": _commit(), **result.card(),
    }
    (args.out / "segmenter.card.json").write_text(json.dumps(card, indent=2) + "\n", encoding="utf-8")
    _plot(result.history, args.plot)
    print(f"wrote {onnx_path} ({card['bytes']} bytes, {card['parameters']} parameters)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
