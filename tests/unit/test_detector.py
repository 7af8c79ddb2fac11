import numpy as np
import pytest
import torch

from services.sensor_fusion.detector import (
    GRID_HEIGHT,
    GRID_WIDTH,
    IMAGE_HEIGHT,
    IMAGE_WIDTH,
    STRIDE,
    DetectorOutput,
    decode,
    person_detector,
    save_weights,
)
from services.sensor_fusion.validation import PersonBox
from tools.detector.data import generate
from tools.detector.train import average_precision, iou, train


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def frames():
    return generate(16, seed=5)


@pytest.mark.parametrize("channels", [1, 2])
def test_output_shapes(channels):
    model = person_detector(in_channels=channels).eval()
    out = model(torch.rand(2, channels, IMAGE_HEIGHT, IMAGE_WIDTH))
    assert out.heatmap.shape == (2, 1, GRID_HEIGHT, GRID_WIDTH)
    assert out.size.shape == (2, 2, GRID_HEIGHT, GRID_WIDTH)
    assert out.offset.shape == (2, 2, GRID_HEIGHT, GRID_WIDTH)


def test_wrong_input_shape_is_rejected():
    with pytest.raises(ValueError, match="expected"):
        person_detector(in_channels=2)(torch.zeros(1, 1, IMAGE_HEIGHT, IMAGE_WIDTH))


def test_weights_are_small():
    model = person_detector(in_channels=2)
    assert sum(p.numel() for p in model.parameters()) * 4 < 2e6


def test_decode_hand_made_heatmap():
    heatmap = torch.full((1, 1, GRID_HEIGHT, GRID_WIDTH), -10.0)
    heatmap[0, 0, 8, 12] = 5.0
    heatmap[0, 0, 8, 13] = 2.0  # a neighbour of the peak: suppressed
    size = torch.zeros(1, 2, GRID_HEIGHT, GRID_WIDTH)
    size[0, :, 8, 12] = torch.tensor([80 / IMAGE_WIDTH, 160 / IMAGE_HEIGHT])
    offset = torch.zeros(1, 2, GRID_HEIGHT, GRID_WIDTH)
    offset[0, :, 8, 12] = torch.tensor([0.5, 0.25])
    (boxes,) = decode(DetectorOutput(heatmap, size, offset), score_threshold=0.5)
    assert len(boxes) == 1
    cx, cy = 12.5 * STRIDE, 8.25 * STRIDE
    box = boxes[0]
    assert box.left == pytest.approx(cx - 40, abs=1e-3)
    assert box.right == pytest.approx(cx + 40, abs=1e-3)
    assert box.top == pytest.approx(cy - 80, abs=1e-3)
    assert box.bottom == pytest.approx(cy + 80, abs=1e-3)
    assert box.score == pytest.approx(torch.sigmoid(torch.tensor(5.0)).item())
    assert decode(DetectorOutput(heatmap, size, offset), score_threshold=0.999) == [[]]


def test_decode_keeps_every_peak_unless_asked_for_fewer():
    # Seven people in view: a cap would drop a box, and its person would count as a miss.
    heatmap = torch.full((1, 1, GRID_HEIGHT, GRID_WIDTH), -10.0)
    for i in range(7):
        heatmap[0, 0, 2 + 2 * i, 3 * i] = 1.0 + i
    outputs = DetectorOutput(heatmap, torch.full((1, 2, GRID_HEIGHT, GRID_WIDTH), 0.1),
                             torch.zeros(1, 2, GRID_HEIGHT, GRID_WIDTH))  # fmt: skip
    (boxes,) = decode(outputs, score_threshold=0.5)
    assert len(boxes) == 7
    assert [b.score for b in boxes] == sorted((b.score for b in boxes), reverse=True)
    (best,) = decode(outputs, score_threshold=0.5, max_detections=3)
    assert best == boxes[:3]


def test_weights_round_trip_and_config_mismatch(tmp_path):
    model = person_detector(in_channels=2).eval()
    path = tmp_path / "dt_cnn.pt"
    save_weights(model, path)
    loaded = person_detector(in_channels=2, weights=path)
    x = torch.rand(1, 2, IMAGE_HEIGHT, IMAGE_WIDTH)
    with torch.no_grad():
        assert torch.equal(model(x).heatmap, loaded(x).heatmap)
    with pytest.raises(ValueError, match="trained with config"):
        person_detector(in_channels=1, weights=path)
    torch.save({"something": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a person-detector"):
        person_detector(in_channels=2, weights=tmp_path / "other.pt")


def test_dataset_boxes_lie_on_the_worker(frames):
    assert frames.images.shape == (16, 2, IMAGE_HEIGHT, IMAGE_WIDTH)
    assert frames.images.dtype == np.uint8
    with_box = [i for i, b in enumerate(frames.boxes) if b is not None]
    assert with_box, "no frame with a visible worker"
    for i in with_box:
        box = frames.boxes[i]
        assert frames.worker_present[i]
        assert 0 <= box.left < box.right <= IMAGE_WIDTH
        assert 0 <= box.top < box.bottom <= IMAGE_HEIGHT
        u, v = frames.head_uv[i]
        if 0 <= u < IMAGE_WIDTH and 0 <= v < IMAGE_HEIGHT:
            assert box.left <= u < box.right and box.top <= v < box.bottom
    absent = np.flatnonzero(~frames.worker_present)
    assert len(absent) > 0, "no frame without a worker"
    for i in absent:
        assert frames.boxes[i] is None


def test_dataset_is_deterministic(frames):
    again = generate(3, seed=5)
    assert np.array_equal(again.images, frames.images[:3])
    assert again.boxes == frames.boxes[:3]


def test_average_precision_and_iou():
    gt = PersonBox(10, 10, 50, 90)
    assert iou(gt, gt) == pytest.approx(1.0)
    assert iou(gt, PersonBox(100, 10, 140, 90)) == 0.0
    perfect = [[PersonBox(10, 10, 50, 90, 0.9)], [], [PersonBox(0, 0, 5, 5, 0.2)]]
    assert average_precision(perfect, [gt, None, None], 0.5) == pytest.approx(1.0)
    ranked_wrong = [[PersonBox(10, 10, 50, 90, 0.3)], [PersonBox(0, 0, 5, 5, 0.9)]]
    assert average_precision(ranked_wrong, [gt, None], 0.5) == pytest.approx(0.5)


def test_tiny_training_lowers_the_loss(frames):
    _, losses = train(
        frames, "dt", epochs=5, seed=0, batch_size=4, lr=3e-3, max_steps=12, show_progress=False
    )
    assert len(losses) == 12
    assert np.mean(losses[-3:]) < losses[0]
