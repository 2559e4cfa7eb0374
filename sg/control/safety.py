"""The greeter's safety distances, one definition for the policy and every robot backend."""

from __future__ import annotations

SOCIAL_DISTANCE_M = 1.0  # an approach never brings the robot closer than this to a person
# People sway and lean while they gesture (a handshake or thumbs up moves the hips a few cm
# toward the robot), so an approach ends this far beyond its commanded distance: the person's
# own motion must not bring them inside the social distance of a robot that has stopped.
APPROACH_MARGIN_M = 0.10


def approach_stop_distance(stop_at: float) -> float:
    """Where an approach commanded to end at ``stop_at`` metres from a person really stops."""
    return max(float(stop_at), SOCIAL_DISTANCE_M) + APPROACH_MARGIN_M
