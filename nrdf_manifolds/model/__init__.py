"""The learned prior: the NRDF network, its checkpoints and its training.

``nrdf`` (the network, loading by name or folder) builds on ``checkpoint`` (the file format);
``training`` (the loop) and ``diagnostics`` use both, ``training`` with ``losses`` (the loss
terms), ``training_data`` (stages, batches, the validation subset) and ``run_folder`` (the lock,
resuming, the loss curve); ``official`` reads the paper's released prior.
"""

from typing import TYPE_CHECKING

from .._lazy import lazy

if TYPE_CHECKING:  # imported on first use (nrdf_manifolds/_lazy.py)
    from .checkpoint import save_checkpoint
    from .nrdf import NRDF, NRDFConfig, load_checkpoint, load_prior, pose_features
    from .official import OfficialNRDF, load_official


__all__ = ["NRDF", "NRDFConfig", "OfficialNRDF", "load_checkpoint", "load_official", "load_prior", "pose_features", "save_checkpoint"]

__getattr__, __dir__ = lazy(__name__, __file__)
