"""The Robot interface: what executes a greeter command (G1 in MuJoCo, or the real G1)."""

from __future__ import annotations

from typing import Protocol, Sequence, runtime_checkable

from sg.types import Command, RobotState

SOCIAL_DISTANCE_M = 1.0  # an approach never brings the robot closer than this to a person
# People sway and lean while they gesture (a handshake or thumbs up moves the hips a few cm
# toward the robot), so an approach ends this far beyond its commanded distance: the person's
# own motion must not bring them inside the social distance of a robot that has stopped.
APPROACH_MARGIN_M = 0.10


def approach_stop_distance(stop_at: float) -> float:
    """Where an approach commanded to end at ``stop_at`` metres from a person really stops."""
    return max(float(stop_at), SOCIAL_DISTANCE_M) + APPROACH_MARGIN_M


@runtime_checkable
class Robot(Protocol):
    """Executes behaviours on its own sensing and reports its state (the G1, real or simulated).

    The robot steers on what it is told it perceives (``observe``) and on its own odometry;
    nothing else about the people reaches it.
    """

    def observe(self, now: float, people: Sequence, fresh_prediction: bool) -> None:
        """The latest perception: people (``track_id``, ``distance``, ``xyxy``, ``last_seen``), and
        whether the recognizer produced a prediction this frame (the watchdog's heartbeat)."""
        ...

    def execute(self, command: Command) -> None:
        """Start a behaviour; ``HALT`` must stop all base motion at once."""
        ...

    def tick(self, now: float | None = None) -> None:
        """One control step at ``now`` (watchdog, safety checks, approach, arm phases)."""
        ...

    def state(self) -> RobotState:
        """The robot's current state."""
        ...

    def reset(self, now: float = 0.0) -> None:
        """Stop and forget people, plans and odometry (between trials)."""
        ...

    def close(self) -> None:
        """Stop the base and release the connection (safe to call twice)."""
        ...
