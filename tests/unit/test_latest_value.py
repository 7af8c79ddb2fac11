"""The latest-value holder: newest by arrival, or by capture stamp."""

from types import SimpleNamespace

from common.runtime import Counters, LatestValue


def _sample(capture_ns: int, distance_m: float) -> SimpleNamespace:
    return SimpleNamespace(source_stamp_ns=capture_ns, distance_m=distance_m)


def test_by_capture_a_late_sample_never_replaces_a_newer_capture():
    counters = Counters()
    latest = LatestValue("closest", counters, by_capture_s=60.0)
    assert latest.put(_sample(200, 0.90))
    # A slower replica's measurement of an earlier frame, further away, arrives last.
    assert not latest.put(_sample(100, 0.97))
    assert latest.peek().distance_m == 0.90
    assert counters.snapshot()["out_of_order.closest"] == 1
    assert latest.put(_sample(200, 0.88)) and latest.peek().distance_m == 0.88  # same capture
    assert latest.put(_sample(300, 0.80)) and latest.take().source_stamp_ns == 300


def test_by_capture_a_sample_stamped_ahead_shuts_the_stream_out_only_for_a_while():
    # A held sample older than the window (here 0 s) no longer outranks older captures: one
    # stamped ahead of its clock cannot hold the decisions on itself.
    latest = LatestValue("closest", Counters(), by_capture_s=0.0)
    latest.put(_sample(10**18, 0.90))
    assert latest.put(_sample(100, 0.95)) and latest.peek().source_stamp_ns == 100


def test_by_arrival_the_last_sample_is_the_newest():
    counters = Counters()
    latest = LatestValue("state", counters)
    latest.put(_sample(200, 0.0))
    assert latest.put(_sample(100, 0.0)) and latest.peek().source_stamp_ns == 100
    assert counters.snapshot()["dropped.state"] == 1 and "out_of_order.state" not in (
        counters.snapshot()
    )
