"""SocioGesture: the robot-side system (encoding, recognizer, uncertainty, controller, adaptation)."""

__version__ = "0.1.0"
