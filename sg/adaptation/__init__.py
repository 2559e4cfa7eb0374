"""Offline adaptation (paper §3.3): uncertain-segment mining and storage, labelling, and the gated fine-tune."""
