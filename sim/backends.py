"""The simulated world's backends, added to ``sg.runtime.backends``' registries on import.

Each takes the ``World`` from ``BuildContext.world``: the head camera renders it, the detector reads
its segmentation image, the pose sensor projects its avatars (``WorldConfig.sensing`` says how), and
the robot is the world's G1 (``sg.hardware.g1.G1Robot`` over the simulated link).
"""

from __future__ import annotations

from sg.runtime.backends import CAMERAS, DETECTORS, POSE_ESTIMATORS, ROBOTS, BackendConfig, BackendError, BuildContext

SIM_BACKENDS = BackendConfig(camera="sim-head", detector="sim-segmentation", pose="sim-projected", robot="sim-g1")


def _world(ctx: BuildContext, kind: str):
    if ctx.world is None:
        raise BackendError(f"BackendConfig.{kind}: the simulated backends need BuildContext(world=sim.world.World)")
    return ctx.world


CAMERAS["sim-head"] = lambda config, ctx: _world(ctx, "camera").camera
DETECTORS["sim-segmentation"] = lambda config, ctx: _world(ctx, "detector").detector
POSE_ESTIMATORS["sim-projected"] = lambda config, ctx: _world(ctx, "pose").pose_estimator
ROBOTS["sim-g1"] = lambda config, ctx: _world(ctx, "robot").robot
