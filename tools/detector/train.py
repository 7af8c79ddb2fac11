"""Train, evaluate and compare the person detector variants (DT-CNN, D-CNN, T-CNN).

Consumes simulator frames from `tools.detector.data.generate` (a seed, decoys on); produces

- `train`: a `PersonDetector` for one variant and its loss curve, deterministic for a seed
  (one CPU thread, seeded shuffles and horizontal flips);
- `evaluate`: on held-out frames, AP at IoU 0.5 over the set (mAP, one class), FP % = share
  of frames with a false detection (any detection on a frame without a person, or one not
  matching the person at IoU 0.5) and FN % = share of persons not detected, at a score
  threshold;
- `report(out_dir)`: trains and evaluates the three variants on the same frames and writes
  `detector_report.md` (a table), `detector_report.json` and `detector_report.png` (bar plot)
  next to the figures of the paper's table II, labelled as the paper's.

The command line is `python -m tools.detector` (see its --help).
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from services.sensor_fusion.detector import (
    GRID_HEIGHT,
    GRID_WIDTH,
    IMAGE_HEIGHT,
    IMAGE_WIDTH,
    STRIDE,
    DetectorOutput,
    PersonDetector,
    decode,
    person_detector,
    save_weights,
)
from services.sensor_fusion.person_check import DEFAULT_WEIGHTS
from services.sensor_fusion.validation import PersonBox
from tools.detector.data import VARIANT_CHANNELS, DetectorDataset, generate
from tools.progress import print_progress

WEIGHTS_DIR = DEFAULT_WEIGHTS.parent
NAMES = {"d": "D-CNN", "t": "T-CNN", "dt": "DT-CNN"}
# The paper's table II (mAP %, FP %, FN %), for comparison only.
PAPER_TABLE_II = {"d": (65.09, 36.87, 17.53), "t": (62.76, 64.35, 4.37), "dt": (57.54, 2.47, 11.85)}
SIZE_WEIGHT = 5.0
OFFSET_WEIGHT = 1.0
# The best five boxes of each image are scored, as in the committed detector report (a
# frame of the dataset shows one worker at most).
EVALUATED_BOXES = 5


def default_weights_path(variant: str) -> Path:
    return WEIGHTS_DIR / f"{variant}_cnn.pt"


@dataclass(frozen=True)
class Metrics:
    map50: float  # %
    false_positive: float  # % of frames
    false_negative: float  # % of persons
    frames: int
    persons: int


def targets(
    boxes: Sequence[PersonBox | None],
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Heatmap (N, 1, H, W) with a Gaussian per box, and at each centre cell the size and
    offset targets (N, 2, H, W) and a mask (N, 1, H, W)."""
    n = len(boxes)
    heatmap = torch.zeros(n, 1, GRID_HEIGHT, GRID_WIDTH)
    size = torch.zeros(n, 2, GRID_HEIGHT, GRID_WIDTH)
    offset = torch.zeros(n, 2, GRID_HEIGHT, GRID_WIDTH)
    mask = torch.zeros(n, 1, GRID_HEIGHT, GRID_WIDTH)
    rows = torch.arange(GRID_HEIGHT, dtype=torch.float32)[:, None]
    cols = torch.arange(GRID_WIDTH, dtype=torch.float32)[None, :]
    for i, box in enumerate(boxes):
        if box is None:
            continue
        cx, cy = (box.left + box.right) / 2 / STRIDE, (box.top + box.bottom) / 2 / STRIDE
        c = min(int(cx), GRID_WIDTH - 1)
        r = min(int(cy), GRID_HEIGHT - 1)
        sx = max((box.right - box.left) / STRIDE / 6, 0.7)
        sy = max((box.bottom - box.top) / STRIDE / 6, 0.7)
        gauss = torch.exp(-((cols - c) ** 2) / (2 * sx**2) - ((rows - r) ** 2) / (2 * sy**2))
        heatmap[i, 0] = torch.maximum(heatmap[i, 0], gauss)
        size[i, :, r, c] = torch.tensor(
            [(box.right - box.left) / IMAGE_WIDTH, (box.bottom - box.top) / IMAGE_HEIGHT]
        )
        offset[i, :, r, c] = torch.tensor([cx - c, cy - r])
        mask[i, 0, r, c] = 1.0
    return heatmap, size, offset, mask


def loss_fn(outputs: DetectorOutput, boxes: Sequence[PersonBox | None]) -> Tensor:
    """CenterNet focal loss on the heatmap plus L1 on size and offset at the centre cells."""
    heatmap, size, offset, mask = targets(boxes)
    p = torch.sigmoid(outputs.heatmap).clamp(1e-4, 1 - 1e-4)
    positive = heatmap.eq(1).float()
    pos_loss = -(torch.log(p) * (1 - p) ** 2 * positive).sum()
    neg_loss = -(torch.log(1 - p) * p**2 * (1 - heatmap) ** 4 * (1 - positive)).sum()
    count = max(float(positive.sum()), 1.0)
    focal = (pos_loss + neg_loss) / count
    size_loss = (F.l1_loss(outputs.size, size, reduction="none") * mask).sum() / count
    offset_loss = (F.l1_loss(outputs.offset, offset, reduction="none") * mask).sum() / count
    return focal + SIZE_WEIGHT * size_loss + OFFSET_WEIGHT * offset_loss


def _flipped(box: PersonBox | None) -> PersonBox | None:
    if box is None:
        return None
    return PersonBox(IMAGE_WIDTH - box.right, box.top, IMAGE_WIDTH - box.left, box.bottom)


def train(
    data: DetectorDataset,
    variant: str,
    *,
    epochs: int,
    seed: int,
    batch_size: int = 16,
    lr: float = 2e-3,
    max_steps: int | None = None,
    show_progress: bool = True,
) -> tuple[PersonDetector, list[float]]:
    """Adam on `data` with random horizontal flips; returns the model and the loss per step."""
    torch.manual_seed(seed)
    generator = torch.Generator().manual_seed(seed)
    model = person_detector(in_channels=len(VARIANT_CHANNELS[variant]))
    optimiser = torch.optim.Adam(model.parameters(), lr=lr)
    steps_per_epoch = (len(data) + batch_size - 1) // batch_size
    total = (
        epochs * steps_per_epoch if max_steps is None else min(max_steps, epochs * steps_per_epoch)
    )
    schedule = torch.optim.lr_scheduler.OneCycleLR(optimiser, max_lr=lr, total_steps=total)
    losses: list[float] = []
    model.train()
    for _ in range(epochs):
        order = torch.randperm(len(data), generator=generator).numpy()
        for start in range(0, len(data), batch_size):
            if len(losses) >= total:
                break
            index = order[start : start + batch_size]
            x = data.inputs(variant, index)
            boxes = [data.boxes[i] for i in index]
            flip = torch.rand(len(index), generator=generator) < 0.5
            x[flip] = torch.flip(x[flip], dims=[3])
            boxes = [_flipped(b) if f else b for b, f in zip(boxes, flip.tolist(), strict=True)]
            loss = loss_fn(model(x), boxes)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            schedule.step()
            losses.append(loss.item())
            if show_progress and (len(losses) % max(total // 50, 1) == 0 or len(losses) == total):
                sys.stderr.write(
                    f"\r{NAMES[variant]} step {len(losses)}/{total} loss {losses[-1]:.3f}   "
                )
                sys.stderr.flush()
    if show_progress:
        sys.stderr.write("\n")
    model.eval()
    return model, losses


def iou(a: PersonBox, b: PersonBox) -> float:
    w = max(0.0, min(a.right, b.right) - max(a.left, b.left))
    h = max(0.0, min(a.bottom, b.bottom) - max(a.top, b.top))
    inter = w * h
    union = (a.right - a.left) * (a.bottom - a.top) + (b.right - b.left) * (b.bottom - b.top)
    return inter / (union - inter) if union - inter > 0 else 0.0


def average_precision(
    detections: Sequence[Sequence[PersonBox]], truth: Sequence[PersonBox | None], iou_min: float
) -> float:
    """AP (all-point interpolated) of one class over the set, one ground-truth box per frame."""
    persons = sum(b is not None for b in truth)
    if persons == 0:
        return float("nan")
    ranked = sorted(
        ((box.score, i, box) for i, boxes in enumerate(detections) for box in boxes),
        key=lambda item: -item[0],
    )
    matched = [False] * len(truth)
    hits = []
    for _, i, box in ranked:
        gt = truth[i]
        hit = gt is not None and not matched[i] and iou(box, gt) >= iou_min
        if hit:
            matched[i] = True
        hits.append(hit)
    if not hits:
        return 0.0
    tp = np.cumsum(hits)
    precision = tp / np.arange(1, len(hits) + 1)
    recall = tp / persons
    precision = np.maximum.accumulate(precision[::-1])[::-1]
    previous = np.concatenate([[0.0], recall[:-1]])
    return float(np.sum((recall - previous) * precision))


@torch.no_grad()
def detect(model: PersonDetector, data: DetectorDataset, variant: str, threshold: float):
    out: list[list[PersonBox]] = []
    for start in range(0, len(data), 32):
        outputs = model(data.inputs(variant, slice(start, start + 32)))
        out.extend(decode(outputs, threshold, max_detections=EVALUATED_BOXES))
    return out


def evaluate(
    model: PersonDetector,
    data: DetectorDataset,
    variant: str,
    score_threshold: float = 0.5,
    iou_min: float = 0.5,
) -> Metrics:
    """mAP over `data` (detections from score 0.05), FP % and FN % at `score_threshold`."""
    model.eval()
    detections = detect(model, data, variant, 0.05)
    map50 = average_precision(detections, data.boxes, iou_min)
    false_frames = missed = 0
    for boxes, gt in zip(detections, data.boxes, strict=True):
        kept = [b for b in boxes if b.score >= score_threshold]
        matches = [gt is not None and iou(b, gt) >= iou_min for b in kept]
        if not all(matches):
            false_frames += 1
        if gt is not None and not any(matches):
            missed += 1
    persons = sum(b is not None for b in data.boxes)
    return Metrics(
        map50=100.0 * map50,
        false_positive=100.0 * false_frames / max(len(data), 1),
        false_negative=100.0 * missed / max(persons, 1),
        frames=len(data),
        persons=persons,
    )


def report(
    out_dir: Path,
    *,
    frames: int = 300,
    eval_frames: int = 100,
    epochs: int = 8,
    seed: int = 1,
    weights_dir: Path | None = None,
) -> dict[str, Metrics]:
    """Train and evaluate D-, T- and DT-CNN on the same frames; write the table and the plot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    data = generate(frames, seed, lambda d, t: print_progress(d, t, "train frames"))
    held_out = generate(eval_frames, seed + 1000, lambda d, t: print_progress(d, t, "eval frames"))
    results: dict[str, Metrics] = {}
    seconds: dict[str, float] = {}
    for variant in ("d", "t", "dt"):
        start = time.perf_counter()
        model, _ = train(data, variant, epochs=epochs, seed=seed)
        seconds[variant] = time.perf_counter() - start
        results[variant] = evaluate(model, held_out, variant)
        if weights_dir is not None:
            save_weights(model, weights_dir / f"{variant}_cnn.pt")
    lines = [
        "# Person detector: D-CNN, T-CNN, DT-CNN",
        "",
        f"Simulator frames with decoys: {frames} training (seed {seed}), {eval_frames} held-out "
        f"(seed {seed + 1000}, {held_out.boxes.count(None)} without a visible worker); "
        f"{epochs} epochs, CPU, one thread. mAP = AP at IoU 0.5; FP % = frames with a false "
        "detection; FN % = persons missed (score >= 0.5).",
        "",
        "| variant | mAP % | FP % | FN % | train s | paper mAP % | paper FP % | paper FN % |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for variant, m in results.items():
        p = PAPER_TABLE_II[variant]
        lines.append(
            f"| {NAMES[variant]} | {m.map50:.2f} | {m.false_positive:.2f} | "
            f"{m.false_negative:.2f} | {seconds[variant]:.0f} | {p[0]:.2f} | {p[1]:.2f} | "
            f"{p[2]:.2f} |"
        )
    lines += ["", "Paper columns: Costanzo et al., table II (their real data), for reference only."]
    (out_dir / "detector_report.md").write_text("\n".join(lines) + "\n")
    summary = {
        "train_frames": frames, "eval_frames": eval_frames, "epochs": epochs, "seed": seed,
        "variants": {NAMES[v]: {**asdict(m), "train_s": seconds[v]} for v, m in results.items()},
        "paper_table_ii": {NAMES[v]: dict(zip(("map50", "false_positive", "false_negative"), p,
                                              strict=True)) for v, p in PAPER_TABLE_II.items()},
    }  # fmt: skip
    (out_dir / "detector_report.json").write_text(json.dumps(summary, indent=2) + "\n")
    figure, axes = plt.subplots(1, 3, figsize=(11, 3.5))
    x = np.arange(3)
    for k, (axis, title) in enumerate(zip(axes, ("mAP %", "FP %", "FN %"), strict=True)):
        ours = [(m.map50, m.false_positive, m.false_negative)[k] for m in results.values()]
        paper = [PAPER_TABLE_II[v][k] for v in results]
        axis.bar(x - 0.2, ours, 0.4, label="this simulator")
        axis.bar(x + 0.2, paper, 0.4, label="paper (table II)")
        axis.set_xticks(x, [NAMES[v] for v in results])
        axis.set_title(title)
    axes[0].legend(fontsize=8, loc="lower right")
    figure.tight_layout()
    figure.savefig(out_dir / "detector_report.png", dpi=100)
    plt.close(figure)
    return results
