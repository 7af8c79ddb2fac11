"""One valid instance of every message, for round-trip and rejection tests."""

from __future__ import annotations

import numpy as np

from common import messages as m

HEADER = {"cell": "c1", "seq": 7, "stamp_ns": 1_000_000_123, "source_stamp_ns": 999_000_000}


def all_samples() -> list[m.Message]:
    rng = np.random.default_rng(0)
    pose = np.eye(4)
    pose[:3, 3] = [0.6, -2.0, 0.9]
    return [
        m.DepthFrame(
            **HEADER, camera="kinect", depth_mm=rng.integers(0, 4500, (42, 51), dtype=np.uint16)
        ),
        m.ThermalFrame(
            **HEADER,
            camera="thermal",
            temperature_c=rng.uniform(20, 37, (28, 38)).astype(np.float32),
        ),
        m.CameraInfo(
            **HEADER,
            camera="kinect",
            kind="depth",
            model="Kinect v2-like",
            width=512,
            height=424,
            fx=365.0,
            fy=365.0,
            cx=255.5,
            cy=211.5,
            pose_cell_from_camera=pose,
            min_range_m=0.5,
            max_range_m=4.5,
            rate_hz=30.0,
        ),
        m.RobotState(
            **HEADER,
            q=rng.uniform(-1, 1, 7),
            q_dot=rng.uniform(-1, 1, 7),
            tcp_pose=pose,
            link_spheres=np.hstack([rng.uniform(-1, 1, (5, 3)), np.full((5, 1), 0.07)]),
            sphere_link=np.array([0, 1, 1, 2, 3], dtype=np.int16),
            link_names=("base_link", "link_s", "link_l", "link_e"),
            applied_k=0.5,
            k_override=0.5,
            k_watchdog=1.0,
            mode="reduced",
            override_age_s=0.01,
            override_source_stamp_ns=998_000_000,
            overrides_rejected=0,
            task_time_s=3.2,
            cycle=2,
            clock="realtime",
            stop_time_s=0.3,
            rise_rate_per_s=2.0,
            watchdog_timeout_s=0.1,
        ),
        m.HumanClusters(
            **HEADER,
            points=rng.uniform(-1, 1, (10, 3)).astype(np.float32),
            temperatures_c=np.full(10, 34.0, np.float32),
            point_cluster=np.array([0] * 6 + [1] * 4, dtype=np.int32),
            ids=(3, 8),
            labels=("person", "unverified"),
            confidences=(0.9, 0.0),
        ),
        m.ClosestPoints(
            **HEADER,
            present=True,
            human_point=np.array([1.0, 0.0, 0.3]),
            robot_point=np.array([0.5, 0.0, 0.4]),
            distance_m=0.51,
            link_index=6,
            cluster_id=3,
            human_temperature_c=34.5,
            tracked_point=np.array([1.0, 0.0, 0.3]),
            tracked_velocity=np.zeros(3),
            tracked_covariance=np.eye(6),
            robot_point_velocity=np.zeros(3),
        ),
        m.RegionPrediction(
            **HEADER,
            labels=(-1, 0, 1, 2, 3, 4, 5),
            probabilities=np.full(7, 1 / 7),
            region=2,
            region_closest_to_robot=0,
            region_lower_m=(0.37, -0.4, 0.0),
            region_upper_m=(0.53, -0.2, 0.33),
        ),
        m.NextPartPrediction(**HEADER, part=4, probabilities=np.full(6, 1 / 6)),
        m.SpeedOverride(
            **HEADER,
            k=0.3,
            separation_m=1.2,
            warning_m=2.4,
            distance_m=1.5,
            alpha=1.0,
            v_h=1.6,
            v_r=0.5,
            t_r=0.15,
            t_s=0.3,
            b=0.075,
            c=0.208,
            z_s=0.1,
            z_r=0.02,
            mode="fis",
            reason="",
        ),
        m.SimTruth(
            **HEADER,
            step=12,
            worker_present=True,
            keypoints=rng.uniform(-1, 1, (3, 3)),
            keypoint_names=("head", "l_hand", "r_hand"),
            reaching_region=4,
            reaching_hand="right",
            reach_start_ns=900_000_000,
            reach_end_ns=None,
            min_distance_m=0.42,
            closest_human_point=np.zeros(3),
            closest_robot_point=np.ones(3),
            motion_source="procedural",
        ),
        m.SimClock(**HEADER, step=3, sim_time_ns=100_000_000),
        m.ReachStart(**HEADER, region=4, hand="right"),
        m.ServiceStatus(
            **HEADER,
            service="robot_bridge",
            instance="h-1",
            state="running",
            uptime_s=3.0,
            counters={"received.override": 4},
            processing_ms_p50=0.1,
            processing_ms_p99=0.4,
            config_digest="abc",
            notes=("held still by its watchdog",),
            details={"rate_hz": 125.0},
        ),
    ]
