"""Uncertain-segment mining and storage for offline labelling and adaptation (paper §3.3)."""

from sg.adaptation.segments.miner import MinerStats, SegmentMiner
from sg.adaptation.segments.store import LabelRecord, SegmentRecord, SegmentStore, SegmentStoreError

__all__ = ["LabelRecord", "MinerStats", "SegmentMiner", "SegmentRecord", "SegmentStore", "SegmentStoreError"]
