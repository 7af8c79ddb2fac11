import contextlib
import json
import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common import messages as m
from common.codec import MAGIC, CodecError, decode, encode
from tests.message_samples import HEADER, all_samples

SAMPLES = all_samples()


def _equal(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b)
    return a == b


def test_every_message_model_has_a_sample():
    assert {type(s) for s in SAMPLES} == set(m.ALL_MESSAGES)


@pytest.mark.parametrize("message", SAMPLES, ids=lambda s: type(s).__name__)
def test_round_trip(message):
    decoded = decode(type(message), encode(message))
    assert type(decoded) is type(message)
    for name in type(message).model_fields:
        assert _equal(getattr(decoded, name), getattr(message, name)), name


@pytest.mark.parametrize("message", SAMPLES, ids=lambda s: type(s).__name__)
def test_messages_are_frozen_and_forbid_extras(message):
    with pytest.raises(ValueError):
        type(message).model_validate({**message.model_dump(), "unexpected": 1})
    with pytest.raises(ValueError):
        message.cell = "other"  # type: ignore[misc]


def test_decoded_arrays_are_read_only():
    frame = decode(m.DepthFrame, encode(SAMPLES[0]))
    with pytest.raises(ValueError):
        frame.depth_mm[0, 0] = 1


def _rewrite(payload: bytes, edit) -> bytes:
    """Re-pack a sample after editing its header dict; arrays are kept as they are."""
    (length,) = struct.unpack_from("<I", payload, 4)
    header = json.loads(payload[8 : 8 + length])
    edit(header)
    raw = json.dumps(header).encode()
    raw += b" " * (-(8 + len(raw)) % 8)
    return MAGIC + struct.pack("<I", len(raw)) + raw + payload[8 + length :]


@pytest.mark.parametrize("field", ["seq", "stamp_ns", "source_stamp_ns"])
@pytest.mark.parametrize("message", SAMPLES, ids=lambda s: type(s).__name__)
def test_a_stamp_beyond_int64_is_refused(message, field):
    """JSON carries integers of any size: one past int64 nanoseconds (year 2262) would
    overflow where a service turns it into seconds, so it never gets that far."""
    payload = _rewrite(encode(message), lambda header: header["v"].__setitem__(field, 2**63))
    with pytest.raises(CodecError):
        decode(type(message), payload)
    fits = _rewrite(encode(message), lambda header: header["v"].__setitem__(field, 2**63 - 1))
    assert getattr(decode(type(message), fits), field) == 2**63 - 1


def _depth_payload() -> bytes:
    return encode(SAMPLES[0])


def test_rejects_wrong_dtype():
    def to_float(h):
        h["a"][0]["d"] = "<f4"

    with pytest.raises(CodecError, match="dtype"):
        decode(m.DepthFrame, _rewrite(_depth_payload(), to_float))


def test_rejects_wrong_shape_and_size():
    def transpose(h):
        h["a"][0]["s"] = [51, 43]

    def flatten(h):
        h["a"][0]["s"] = [42 * 51]

    with pytest.raises(CodecError):
        decode(m.DepthFrame, _rewrite(_depth_payload(), transpose))
    with pytest.raises(CodecError, match="dimensions"):
        decode(m.DepthFrame, _rewrite(_depth_payload(), flatten))


def test_rejects_truncated_and_padded_payloads():
    payload = _depth_payload()
    with pytest.raises(CodecError):
        decode(m.DepthFrame, payload[:-16])
    with pytest.raises(CodecError):
        decode(m.DepthFrame, payload + b"\0" * 8)


def test_rejects_fixed_dimension_mismatch():
    state = next(s for s in SAMPLES if isinstance(s, m.RobotState))

    def wrong_pose(h):
        for d in h["a"]:
            if d["n"] == "link_spheres":
                d["s"] = [4, 5]

    with pytest.raises(CodecError):
        decode(m.RobotState, _rewrite(encode(state), wrong_pose))


def test_rejects_non_finite_values():
    info = next(s for s in SAMPLES if isinstance(s, m.CameraInfo))
    payload = bytearray(encode(info))
    nan = struct.pack("<d", float("nan"))
    # The pose is the only array: overwrite its first element.
    payload[-16 * 8 : -16 * 8 + 8] = nan
    with pytest.raises(CodecError, match="NaN"):
        decode(m.CameraInfo, bytes(payload))


def test_rejects_another_message_type_and_version():
    with pytest.raises(CodecError, match="expected a ThermalFrame"):
        decode(m.ThermalFrame, _depth_payload())

    def bump(h):
        h["v"]["schema_version"] = 2

    with pytest.raises(CodecError, match="schema version"):
        decode(m.DepthFrame, _rewrite(_depth_payload(), bump))


def test_rejects_invalid_field_values():
    override = next(s for s in SAMPLES if isinstance(s, m.SpeedOverride))

    def too_fast(h):
        h["v"]["k"] = 1.5

    with pytest.raises(CodecError, match="k"):
        decode(m.SpeedOverride, _rewrite(encode(override), too_fast))
    prediction = next(s for s in SAMPLES if isinstance(s, m.RegionPrediction))

    def inside_out(h):
        h["v"]["region_upper_m"] = [0.0, 0.0, 0.0]

    def half_a_box(h):
        h["v"]["region_upper_m"] = None

    for broken in (inside_out, half_a_box):
        with pytest.raises(CodecError, match="region"):
            decode(m.RegionPrediction, _rewrite(encode(prediction), broken))


def test_building_a_message_checks_arrays():
    with pytest.raises(ValueError):
        m.DepthFrame(**HEADER, camera="k", depth_mm=np.zeros((2, 2), np.float64))
    with pytest.raises(ValueError):
        m.DepthFrame(**HEADER, camera="k", depth_mm=np.zeros(4, np.uint16))


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=512))
def test_arbitrary_bytes_raise_only_codec_errors(data):
    for model in m.ALL_MESSAGES:
        with pytest.raises(CodecError):
            decode(model, data)


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_mutated_samples_raise_only_codec_errors(data):
    message = data.draw(st.sampled_from(SAMPLES))
    payload = bytearray(encode(message))
    for _ in range(data.draw(st.integers(1, 8))):
        index = data.draw(st.integers(0, len(payload) - 1))
        payload[index] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(payload)))
    with contextlib.suppress(CodecError):
        decode(type(message), bytes(payload[:cut]))


@settings(max_examples=200, deadline=None)
@given(
    st.recursive(
        st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
        lambda children: (
            st.lists(children, max_size=4)
            | st.dictionaries(st.text(max_size=4), children, max_size=4)
        ),
        max_leaves=20,
    )
)
def test_arbitrary_json_headers_raise_only_codec_errors(header):
    raw = json.dumps(header).encode()
    payload = MAGIC + struct.pack("<I", len(raw)) + raw
    for model in m.ALL_MESSAGES:
        with pytest.raises(CodecError):
            decode(model, payload)


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats() | st.text(max_size=6),
    lambda children: st.lists(children, max_size=3),
    max_leaves=6,
)


@settings(max_examples=400, deadline=None)
@given(st.data())
def test_forged_values_inside_a_valid_header_raise_only_codec_errors(data):
    """Shapes, dtypes and field values forged in an otherwise well-formed sample."""
    message = data.draw(st.sampled_from(SAMPLES))
    payload = encode(message)

    def forge(header):
        if header["a"] and data.draw(st.booleans()):
            descriptor = data.draw(st.sampled_from(header["a"]))
            descriptor["s"] = data.draw(st.lists(st.integers(-2, 2**40), max_size=4))
            if data.draw(st.booleans()):
                descriptor["d"] = data.draw(st.sampled_from(["<u2", "<f4", "<f8", "|b1", "x"]))
        else:
            field = data.draw(st.sampled_from(sorted(header["v"])))
            header["v"][field] = data.draw(JSON_VALUES)

    with contextlib.suppress(CodecError):
        decode(type(message), _rewrite(payload, forge))


def test_a_robot_state_without_link_spheres_is_refused():
    # Perception measures people against the spheres: with none, nobody is ever near.
    state = next(s for s in SAMPLES if isinstance(s, m.RobotState))
    bodiless = m.RobotState.model_construct(**{
        **dict(state), "link_spheres": np.zeros((0, 4)), "sphere_link": np.zeros(0, np.int16),
    })  # fmt: skip
    with pytest.raises(CodecError, match="no link spheres"):
        decode(m.RobotState, encode(bodiless))


def test_a_robot_state_with_a_sphere_larger_than_any_arm_link_is_refused():
    # The self-filter removes every point within a link sphere: a 50 m one, everybody.
    state = next(s for s in SAMPLES if isinstance(s, m.RobotState))
    spheres = np.array(state.link_spheres)
    spheres[0, 3] = 50.0
    huge = m.RobotState.model_construct(**{**dict(state), "link_spheres": spheres})
    with pytest.raises(CodecError, match="link sphere over 1"):
        decode(m.RobotState, encode(huge))


@pytest.mark.parametrize("field", ["fx", "fy"])
def test_camera_info_with_an_infinite_focal_length_is_refused(field):
    # Every pixel's ray would lie on the optical axis: the whole view in one line.
    info = next(s for s in SAMPLES if isinstance(s, m.CameraInfo))
    with pytest.raises(ValueError, match="finite"):
        m.CameraInfo(**{**info.model_dump(), field: math.inf})


def test_a_closest_pair_needs_its_robot_state_and_every_spheres_gap():
    sample = next(x for x in all_samples() if isinstance(x, m.ClosestPoints))
    fields = sample.model_dump()
    for change in ({"robot_applied_k": None}, {"robot_state_stamp_ns": None},
                   {"sphere_gaps_m": np.zeros(0), "sphere_approach_m_s": np.zeros(0)},
                   {"sphere_gaps_m": np.array([0.0])},
                   {"sphere_gaps_m": np.array([-0.1, 0.3])}):  # fmt: skip
        with pytest.raises(ValueError):
            m.ClosestPoints(**{**fields, **change})
    nobody = {**fields, "present": False, "robot_applied_k": None, "sphere_gaps_m": np.zeros(0),
              "sphere_approach_m_s": np.zeros(0)}  # fmt: skip
    assert not m.ClosestPoints(**nobody).present
