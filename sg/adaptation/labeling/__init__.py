"""Labelling of mined segments (simulation oracle or cloud video model) and their verification.

The cloud client is not imported here: it needs the optional ``google-genai`` package only when used.
"""

from sg.adaptation.labeling.base import MIN_CLIP_S, LabelingError, LabelingSummary, label_store

__all__ = ["MIN_CLIP_S", "LabelingError", "LabelingSummary", "label_store"]
