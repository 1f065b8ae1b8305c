"""The learned prior: the NRDF network and its checkpoints."""

from .checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from .nrdf import NRDF, NRDFConfig, pose_features

__all__ = ["CheckpointError", "NRDF", "NRDFConfig", "load_checkpoint", "pose_features", "save_checkpoint"]
