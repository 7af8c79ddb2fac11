import pytest

from common import keys


def test_stream_keys_follow_the_design():
    assert keys.depth("c1", "kinect") == "hrc/c1/sensors/kinect/depth"
    assert keys.thermal("c1", "optris") == "hrc/c1/sensors/optris/thermal"
    assert keys.camera_info("c1", "kinect") == "hrc/c1/sensors/kinect/info"
    assert keys.robot_state("c1") == "hrc/c1/robot/state"
    assert keys.humans("c1") == "hrc/c1/perception/humans"
    assert keys.closest("c1") == "hrc/c1/perception/closest"
    assert keys.region_prediction("c1") == "hrc/c1/prediction/region"
    assert keys.next_part("c1") == "hrc/c1/prediction/next_part"
    assert keys.override("c1") == "hrc/c1/safety/override"
    assert keys.truth("c1") == "hrc/c1/sim/truth"
    assert keys.alive("c1", "robot_bridge", "h-1") == "hrc/c1/@alive/robot_bridge/h-1"
    assert keys.status("c1", "robot_bridge", "h-1") == "hrc/c1/robot_bridge/h-1/status"


def test_selectors():
    assert keys.alive_all() == "hrc/*/@alive/**"
    assert keys.all_status("c1") == "hrc/c1/*/*/status"
    assert keys.any_cell_override() == "hrc/*/safety/override"
    assert keys.all_camera_info("c1") == "hrc/c1/sensors/*/info"


@pytest.mark.parametrize("bad", ["", "a/b", "*", "**", "a*", "$*", "x?", "c 1", "@alive"])
def test_chunks_with_key_syntax_are_refused(bad):
    with pytest.raises(keys.InvalidKeyChunk):
        keys.robot_state(bad)
    with pytest.raises(keys.InvalidKeyChunk):
        keys.depth("c1", bad)


def test_parsers_invert_the_builders():
    assert keys.parse_alive(keys.alive("c9", "predictor", "x-2")) == ("c9", "predictor", "x-2")
    assert keys.camera_of(keys.depth("c1", "realsense")) == "realsense"
    with pytest.raises(keys.InvalidKeyChunk):
        keys.parse_alive("hrc/c1/robot/state")
    with pytest.raises(keys.InvalidKeyChunk):
        keys.camera_of("hrc/c1/robot/state")
