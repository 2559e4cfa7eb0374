"""Online perception: Camera -> Detector -> Tracker -> PoseEstimator -> track windows -> Recognizer."""
