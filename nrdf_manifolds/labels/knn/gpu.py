"""The FAISS search on a GPU (``device="cuda"``, the ``gpu`` extra): the device argument, the GPUs
the installed FAISS sees, and the GPU copy of an index. Training, adding and the exact re-rank
stay on the CPU."""

from __future__ import annotations

from typing import Optional, Tuple, Union

import faiss
import torch

from ...errors import FaissGpuError, SettingError

__all__ = ["GPU_MAX_K", "faiss_gpus", "parse_device", "to_gpu"]

#: The most neighbours one FAISS GPU search returns (GPU_MAX_SELECTION_K of faiss >= 1.7.3).
GPU_MAX_K = 2048


def parse_device(device: Union[str, torch.device, None]) -> torch.device:
    try:
        dev = torch.device("cpu" if device is None else device)
    except (RuntimeError, TypeError) as exc:
        raise SettingError(f"device {device!r} is not a torch device ({exc})") from None
    if dev.type not in ("cpu", "cuda"):
        raise SettingError(f"device {device!r}: the FAISS search runs on 'cpu' or 'cuda', not {dev.type!r}")
    return dev


def faiss_gpus() -> int:
    """GPUs the installed FAISS can use (0 for the faiss-cpu wheel)."""
    if not hasattr(faiss, "StandardGpuResources") or not hasattr(faiss, "index_cpu_to_gpu"):
        return 0
    try:
        return int(faiss.get_num_gpus())
    except (AttributeError, RuntimeError):
        return 0


def to_gpu(index: "faiss.Index", dev: torch.device, factory: str, nprobe: Optional[int]) -> Tuple["faiss.Index", object]:
    """A GPU copy of ``index`` on ``dev`` and the GPU resources it needs (keep them alive)."""
    gpus = faiss_gpus()
    if gpus == 0:
        raise FaissGpuError(
            f"device {str(dev)!r} requested, but the installed FAISS (version {faiss.__version__}) has no GPU support "
            "or sees no GPU: install a GPU build (pip install 'nrdf-manifolds[gpu]', i.e. faiss-gpu, in place of "
            "faiss-cpu) or use device='cpu'"
        )
    gpu_id = dev.index or 0
    if gpu_id >= gpus:
        raise FaissGpuError(f"device {str(dev)!r} requested, but FAISS sees {gpus} GPU(s)")
    resources = faiss.StandardGpuResources()
    try:
        gpu_index = faiss.index_cpu_to_gpu(resources, gpu_id, index)
    except RuntimeError as exc:
        raise FaissGpuError(f"FAISS cannot move a {factory!r} index to the GPU ({str(exc).splitlines()[0]})") from None
    if faiss.try_extract_index_ivf(index) is not None:
        faiss.GpuParameterSpace().set_index_parameter(gpu_index, "nprobe", nprobe or 32)
    return gpu_index, resources
