"""The demo summary's figures, whole demo and after its warm-up, from an observer's record."""

from types import SimpleNamespace

from launcher.demo import WARM_UP_S, build_summary, render_markdown


def _observer(k_series, latency):
    return SimpleNamespace(
        streams={}, k_series=k_series, override_latency=latency, distance_errors_m=[],
        truth_series=[], true_distances_moving_m=[], prediction_hits=[],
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
