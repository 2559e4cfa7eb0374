"""Gesture recognition: features (Eq. 1), the dual-stream model, occlusion-aware training, evaluation,
the uncertainty score (Eq. 3), calibration and the inference-time Recognizer."""
