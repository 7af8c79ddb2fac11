"""The demo summary's figures, whole demo and after its warm-up, from an observer's record."""

from types import SimpleNamespace

from launcher.demo import WARM_UP_S, build_summary, render_markdown
from launcher.observer import PredictionHit, reach_progress


def _observer(k_series, latency, prediction_hits=()):
    return SimpleNamespace(
        streams={}, k_series=k_series, override_latency=latency, distance_errors_m=[],
        truth_series=[], true_distances_moving_m=[], prediction_hits=list(prediction_hits),
    )  # fmt: skip


def _summary(observer):
    return build_summary(observer, [], {"safety_fis": 0}, {"safety_fis"}, ["safety_fis"], 20.0,
                         False)  # fmt: skip


def test_after_warm_up_leaves_out_the_start():
    # Held still for the first 6 s (start-up), then at full speed; the first overrides slow.
    k_series = [(t / 10, 0.0 if t < 60 else 1.0, 0, "full") for t in range(200)]
    latency = [(2.0 + t / 10, 90.0 if t < 30 else 20.0) for t in range(150)]
    summary = _summary(_observer(k_series, latency))
    assert summary["robot"]["time_stopped_fraction"] == 0.3
    assert summary["capture_to_override_applied_ms"]["p99"] == 90.0
    steady = summary["after_warm_up"]
    assert steady["from_s"] == 2.0 + WARM_UP_S
    assert steady["time_stopped_fraction"] == 0.0 and steady["k_mean"] == 1.0
    assert steady["capture_to_override_applied_ms"] == {"p50": 20.0, "p99": 20.0, "overrides": 100}
    assert "From 7.0 s (5 s after the first measured override): mean k 1.0, stopped 0 %" in (
        render_markdown(summary)
    )


def test_without_overrides_nothing_is_made_up():
    summary = _summary(_observer([(0.0, 0.0, 0, "stopped")], []))
    assert summary["after_warm_up"] is None
    assert "the safety FIS is not running" in summary["capture_to_override_applied_ms"]
    text = render_markdown(summary)
    assert "stopped 100 % of the time" in text and "From " not in text


def test_a_demo_shorter_than_its_warm_up_says_so():
    summary = _summary(_observer([(t / 10, 0.0, 0, "stopped") for t in range(30)],
                                 [(1.0, 50.0)]))  # fmt: skip
    steady = summary["after_warm_up"]
    assert steady["time_stopped_fraction"] is None
    assert steady["capture_to_override_applied_ms"] is None
    assert "stopped n/a, latency none measured" in render_markdown(summary)


def test_a_reach_is_scored_at_its_first_frame_half_way_through():
    start, end = 1_000_000_000, 1_600_000_000  # a 0.6 s reach, frames every 0.1 s
    assert reach_progress(1_300_000_000, start, end) == 0.5
    assert reach_progress(1_300_000_000, start, None) is None
    # Wrong for the first half (the history cannot tell yet), right from half-way on (the
    # frames out of order); a second reach wrong only half-way; a third whose end is unknown.
    first = [PredictionHit(start, t / 6, t >= 3) for t in (5, 4, 3, 2, 1, 0)]
    second = [PredictionHit(2 * start, t / 6, t != 3) for t in range(6)]
    unknown = [PredictionHit(3 * start, None, True)]
    summary = _summary(_observer([(0.0, 0.0, 0, "stopped")], [], first + second + unknown))
    predictor = summary["predictor"]
    assert predictor["frames_during_reaches"] == 13
    assert predictor["right_during_reaches"] == round(9 / 13, 3)
    assert (predictor["reaches_right_halfway"], predictor["reaches_halfway"]) == (1, 2)
    assert "half-way through a reach, right in 1 of 2 reaches" in render_markdown(summary)
