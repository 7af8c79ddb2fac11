"""Compact person detector on the RGB-MA image of the thermal camera (CenterNet-style).

Consumes a float tensor (N, C, 288, 382) in [0, 1]: the real channels of the RGB-MA image
(`fusion.rgb_ma` divided by 255), C = 2 for DT-CNN (R thermal, G depth), C = 1 for D-CNN
(depth only) or T-CNN (thermal only); the B channel is always 0 and is not used.

The network pads the image to 288x384 and halves it to 144x192, then three strided conv blocks
bring it to 1/8 of that (an 18x24 grid, 16 thermal pixels per cell). Produces, per cell:

- `heatmap`: logits of "a person's box centre is in this cell" (N, 1, 18, 24);
- `size`: the box width and height as fractions of the image width and height (N, 2, 18, 24);
- `offset`: the centre's position inside its cell, in cells (N, 2, 18, 24).

`decode` turns them into `PersonBox`es in thermal-image pixels; `person_detector` builds the
model and loads weights saved by `save_weights` together with the config they were trained with.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from services.sensor_fusion.validation import PersonBox

IMAGE_HEIGHT = 288
IMAGE_WIDTH = 382
PADDED_WIDTH = 384
STRIDE = 16  # thermal pixels per output cell (x2 input pooling, x8 in the backbone)
GRID_HEIGHT = IMAGE_HEIGHT // STRIDE
GRID_WIDTH = PADDED_WIDTH // STRIDE


@dataclass(frozen=True)
class DetectorConfig:
    """What a weights file must agree with."""

    in_channels: int
    width: int = 24  # channels of the first block; doubled by each of the next two

    def __post_init__(self) -> None:
        if self.in_channels not in (1, 2):
            raise ValueError(f"in_channels must be 1 or 2, got {self.in_channels}")


class DetectorOutput(NamedTuple):
    heatmap: Tensor
    size: Tensor
    offset: Tensor


def _block(in_ch: int, out_ch: int, stride: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(in_ch, out_ch, 3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(out_ch),
        nn.ReLU(inplace=True),
        nn.Conv2d(out_ch, out_ch, 3, padding=1, bias=False),
        nn.BatchNorm2d(out_ch),
        nn.ReLU(inplace=True),
    )


def _head(in_ch: int, out_ch: int, hidden: int = 32) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(in_ch, hidden, 3, padding=1), nn.ReLU(inplace=True), nn.Conv2d(hidden, out_ch, 1)
    )


class PersonDetector(nn.Module):
    """Backbone to an 18x24 grid with a centre heatmap, a box-size and a centre-offset head."""

    def __init__(self, config: DetectorConfig) -> None:
        super().__init__()
        self.config = config
        w = config.width
        self.backbone = nn.Sequential(
            _block(config.in_channels, w, 2),
            _block(w, 2 * w, 2),
            _block(2 * w, 4 * w, 2),
            # Dilated context: a person spans several cells.
            nn.Conv2d(4 * w, 4 * w, 3, padding=2, dilation=2, bias=False),
            nn.BatchNorm2d(4 * w),
            nn.ReLU(inplace=True),
        )
        self.heatmap = _head(4 * w, 1)
        self.size = _head(4 * w, 2)
        self.offset = _head(4 * w, 2)
        # Start with a low person prior so the focal loss is stable (CenterNet's bias trick).
        nn.init.constant_(self.heatmap[-1].bias, -2.19)

    def forward(self, x: Tensor) -> DetectorOutput:
        if x.shape[1:] != (self.config.in_channels, IMAGE_HEIGHT, IMAGE_WIDTH):
            raise ValueError(
                f"expected (N, {self.config.in_channels}, {IMAGE_HEIGHT}, {IMAGE_WIDTH}), "
                f"got {tuple(x.shape)}"
            )
        x = F.pad(x, (0, PADDED_WIDTH - IMAGE_WIDTH))
        x = F.avg_pool2d(x, 2)
        features = self.backbone(x)
        return DetectorOutput(
            self.heatmap(features), torch.sigmoid(self.size(features)), self.offset(features)
        )


def decode(
    outputs: DetectorOutput, score_threshold: float = 0.3, max_detections: int | None = None
) -> list[list[PersonBox]]:
    """Boxes per image of the batch: heatmap peaks (3x3 local maxima) scoring at least
    `score_threshold`, best first, clipped to the thermal image; with `max_detections`, only
    that many of the best (never in the safety path: a person whose box were cut off would
    count as a miss)."""
    scores = torch.sigmoid(outputs.heatmap[:, 0])
    peaks = scores == F.max_pool2d(scores[:, None], 3, stride=1, padding=1)[:, 0]
    results: list[list[PersonBox]] = []
    for i in range(scores.shape[0]):
        rows, cols = torch.nonzero(peaks[i] & (scores[i] >= score_threshold), as_tuple=True)
        order = torch.argsort(scores[i, rows, cols], descending=True)[:max_detections]
        boxes = []
        for r, c in zip(rows[order].tolist(), cols[order].tolist(), strict=True):
            cx = (c + float(outputs.offset[i, 0, r, c])) * STRIDE
            cy = (r + float(outputs.offset[i, 1, r, c])) * STRIDE
            w = float(outputs.size[i, 0, r, c]) * IMAGE_WIDTH
            h = float(outputs.size[i, 1, r, c]) * IMAGE_HEIGHT
            boxes.append(
                PersonBox(
                    left=max(cx - w / 2, 0.0),
                    top=max(cy - h / 2, 0.0),
                    right=min(cx + w / 2, float(IMAGE_WIDTH)),
                    bottom=min(cy + h / 2, float(IMAGE_HEIGHT)),
                    score=float(scores[i, r, c]),
                )
            )
        results.append(boxes)
    return results


def save_weights(model: PersonDetector, path: Path) -> None:
    """The state dict together with the config it was trained with."""
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"config": asdict(model.config), "state_dict": model.state_dict()}, path)


def person_detector(
    *, in_channels: int, weights: Path | None = None, width: int = DetectorConfig.width
) -> PersonDetector:
    """The detector for 1 (depth or thermal) or 2 (thermal + depth) input channels; with
    `weights`, loaded from that local file (ValueError if it was trained with another config)."""
    config = DetectorConfig(in_channels=in_channels, width=width)
    model = PersonDetector(config)
    if weights is not None:
        saved = torch.load(Path(weights), map_location="cpu", weights_only=True)
        if not isinstance(saved, dict) or "config" not in saved or "state_dict" not in saved:
            raise ValueError(f"{weights}: not a person-detector weights file")
        if saved["config"] != asdict(config):
            raise ValueError(
                f"{weights}: trained with config {saved['config']}, requested {asdict(config)}"
            )
        model.load_state_dict(saved["state_dict"])
        model.eval()
    return model
