"""The detector's verdicts on simulated frames: the mannequin and the coat rack are not
persons, the worker is."""

from dataclasses import replace

import numpy as np
import pytest

from common.robot_model import sia5d
from services.sensor_fusion.person_check import DEFAULT_WEIGHTS, CheckJob, PersonCheck
from services.sensor_fusion.pipeline import PerceptionConfig, PerceptionPipeline
from services.sensor_fusion.validation import PersonBox, VerdictBook
from services.workcell_sim.motion import ProceduralEpisodes
from services.workcell_sim.scene import default_layout
from services.workcell_sim.world import RobotGeometry, Workcell
from tools.simcell import depth_cameras, pinhole

pytestmark = pytest.mark.skipif(not DEFAULT_WEIGHTS.exists(), reason="no detector weights")


def test_decoys_brought_in_are_not_persons_once_checked():
    model = sia5d()
    q = np.zeros(7)
    centres, radii, links = model.link_spheres(q)
    spheres = np.column_stack([centres, radii])
    robot = RobotGeometry(spheres, model.link_transforms(q)[1:, :3, 3])
    # The background is taken before the mannequin and the coat rack were brought in.
    empty = Workcell(None, seed=21, decoys=False)
    frames = [empty.step(i / 30, robot) for i in range(12)]
    rig = {s.camera_id: s for s in empty.rig}
    cameras = depth_cameras(empty.rig, frames, robot)
    verdicts = VerdictBook()
    pipeline = PerceptionPipeline(PerceptionConfig(), cameras, pinhole(rig["thermal"]), verdicts)
    check = PersonCheck(DEFAULT_WEIGHTS, pinhole(rig["kinect"]), pinhole(rig["thermal"]),
                        verdicts)  # fmt: skip
    cell = Workcell(ProceduralEpisodes(4), seed=22, decoys=True)
    t = 12.0
    frame_set = cell.step(t, robot)
    first = pipeline.process(frame_set.depth_mm, spheres, links, t)
    layout = default_layout()

    def nearest(result, xy):
        return min(result.clusters,
                   key=lambda c: np.linalg.norm(c.points[:, :2].mean(axis=0) - xy))  # fmt: skip

    def largest_near(result, xy):  # a decoy may show as a big piece and flickering bits
        near = [c for c in result.clusters
                if np.linalg.norm(c.points[:, :2].mean(axis=0) - xy) < 0.4]  # fmt: skip
        return max(near, key=lambda c: len(c.points))

    mannequin = largest_near(first, np.array(layout.mannequin_xy))
    coat_rack = largest_near(first, np.array(layout.coat_rack_xy))
    worker = nearest(first, frame_set.truth.keypoints[0, :2])
    assert len({mannequin.cluster_id, coat_rack.cluster_id, worker.cluster_id}) == 3
    for decoy in (mannequin, coat_rack):
        assert decoy.label == "unverified", "before any verdict a cluster is a person"
        assert (
            np.linalg.norm(decoy.points[:, :2].mean(axis=0) - frame_set.truth.keypoints[0, :2])
            > 0.5
        )
    result = first
    for _ in range(verdicts.confirmations):  # "not_person" takes checks in a row
        check.run(CheckJob(t, frame_set.temperature_c["thermal"], frame_set.depth_mm["kinect"],
                           {c.cluster_id: c.points for c in result.clusters}))  # fmt: skip
        t += 0.5
        frame_set = cell.step(t, robot)
        result = pipeline.process(frame_set.depth_mm, spheres, links, t)
    later = result
    labels = {c.cluster_id: c.label for c in later.clusters}
    assert labels[mannequin.cluster_id] == "not_person"
    assert labels[coat_rack.cluster_id] == "not_person"
    assert labels[worker.cluster_id] == "person"
    # The closest pair is the worker's, never the mannequin's.
    assert later.closest_cluster_id == worker.cluster_id


def _thermal_camera():
    rig = {s.camera_id: s for s in Workcell(None, seed=3, decoys=False).rig}
    return pinhole(rig["thermal"])


class _FixedBoxes(PersonCheck):
    """The real check with the detector's boxes given, to test what it records."""

    def __init__(self, boxes: list[PersonBox], camera, verdicts: VerdictBook) -> None:
        super().__init__(DEFAULT_WEIGHTS, camera, camera, verdicts)
        self._given = boxes

    def boxes(self, temperature_c, depth_mm) -> list[PersonBox]:
        return self._given


def test_a_doubted_box_keeps_a_cluster_unverified_and_a_confident_one_makes_a_person():
    camera = _thermal_camera()
    # Points 2 m ahead of the camera on its axis project to its image centre.
    pose = np.asarray(camera.pose_cell_from_camera)
    points = np.tile(pose[:3, 3] + pose[:3, :3] @ [0.0, 0.0, 2.0], (50, 1)).astype(np.float32)
    col, row = camera.cx, camera.cy
    box = PersonBox(col - 20, row - 20, col + 20, row + 20)
    image = np.zeros((2, 2), np.float32), np.zeros((2, 2), np.uint16)
    for score, label in ((0.3, "unverified"), (0.6, "person")):
        verdicts = VerdictBook(confirmations=1)
        check = _FixedBoxes([replace(box, score=score)], camera, verdicts)
        check.run(CheckJob(0.0, *image, {1: points}))
        assert verdicts.label(1, 0.1, 50)[0] == label, score
    verdicts = VerdictBook(confirmations=1)
    _FixedBoxes([], camera, verdicts).run(CheckJob(0.0, *image, {1: points}))
    assert verdicts.label(1, 0.1, 50)[0] == "not_person", "in no box at all"


def test_the_doubt_threshold_lies_below_the_confidence():
    camera = _thermal_camera()
    with pytest.raises(ValueError, match="doubt_threshold"):
        PersonCheck(DEFAULT_WEIGHTS, camera, camera, VerdictBook(), score_threshold=0.3,
                    doubt_threshold=0.4)  # fmt: skip
