"""The real robot's backends, added to ``sg.runtime.backends``' registries on import.

Cameras (OpenCV, RealSense), YOLO11n and RTMW on ONNX Runtime, and the G1 over unitree_sdk2 (or a
dry-run link that logs every call). Optional packages are imported only when a backend is built.
"""

from __future__ import annotations

from sg.core.interfaces import Camera, Detector, PoseEstimator, Robot
from sg.runtime.backends import CAMERAS, DETECTORS, POSE_ESTIMATORS, ROBOTS, BackendConfig, BuildContext, Factory


def _opencv_camera(config: BackendConfig, ctx: BuildContext) -> Camera:
    from sg.hardware.cameras import OpenCVCamera, OpenCVCameraConfig

    src = config.camera_source
    if src.isdigit():
        return OpenCVCamera(OpenCVCameraConfig(source=int(src), width=config.width, height=config.height, fps=config.fps))
    # A video that drives a real robot (not a dry run) plays at its own rate: the robot, its lease and its
    # lidar live on the wall clock, and a replay faster than that would age every lidar scan on the video's.
    return OpenCVCamera(OpenCVCameraConfig(source=src, realtime=config.robot != "g1-dry-run"))


def _realsense_camera(config: BackendConfig, ctx: BuildContext) -> Camera:
    from sg.hardware.cameras import RealSenseCamera, RealSenseCameraConfig

    return RealSenseCamera(RealSenseCameraConfig(width=config.width, height=config.height, fps=config.fps))


def _yolo_detector(config: BackendConfig, ctx: BuildContext) -> Detector:
    from sg.hardware.onnx_detector import OnnxDetector, OnnxDetectorConfig

    return OnnxDetector(OnnxDetectorConfig(model_path=config.det_model, providers=config.providers, threads=config.threads))


def _rtmw_pose(config: BackendConfig, ctx: BuildContext) -> PoseEstimator:
    from sg.hardware.onnx_pose import OnnxPoseConfig, OnnxPoseEstimator

    return OnnxPoseEstimator(OnnxPoseConfig(model_path=config.pose_model, providers=config.providers,
                                            threads=config.threads, camera=config.camera_model))


def _g1_robot(dry_run: bool) -> Factory:
    def factory(config: BackendConfig, ctx: BuildContext) -> Robot:
        from sg.hardware.g1 import G1Robot, G1RobotConfig

        # The real G1 approaches only while its head lidar reports (the protective field); a dry run has none.
        robot_config = G1RobotConfig(camera=config.camera_model, require_lidar=config.lidar and not dry_run)
        if dry_run:
            return G1Robot.dry_run(robot_config, ctx.clock)
        return G1Robot.over_dds(config.domain, config.interface, robot_config, ctx.clock)
    return factory


CAMERAS["opencv"] = _opencv_camera
CAMERAS["realsense"] = _realsense_camera
DETECTORS["yolo11n-onnx"] = _yolo_detector
POSE_ESTIMATORS["rtmw-onnx"] = _rtmw_pose
ROBOTS["g1-dds"] = _g1_robot(dry_run=False)
ROBOTS["g1-dry-run"] = _g1_robot(dry_run=True)
