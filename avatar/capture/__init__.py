"""Multi-view captures: readers of ZJU-MoCap and ARAH folders, camera geometry, and `synth`, our
generator of synthetic ones. Imports avatar.body, bridge and splat_cpu."""

from avatar.capture.data import Camera, DatasetError, MultiViewDataset, load_dataset, look_at

__all__ = ["Camera", "DatasetError", "MultiViewDataset", "load_dataset", "look_at"]
