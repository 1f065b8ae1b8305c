r"""Training sets for distance fields: noisy poses labelled with their distance to the data.

For each noisy pose :math:`\hat\theta` (from :func:`nrdf_manifolds.labels.sampling.sample`) the builder
finds the nearest pose of the data set :math:`\mathcal D` under the chosen pose norm (FAISS
candidates re-ranked by the exact geodesic distance, :class:`nrdf_manifolds.labels.knn.PoseIndex`) and
stores the per-joint distances :math:`d(\hat\theta_j, \theta^\star_j)` to it, so that any label
norm (L2, L1 sum, mean; paper Eq. 15) can be derived later without a new search.

The work is cut into chunks of ``chunk`` samples. Chunk ``c`` draws its samples from a generator
seeded by ``(seed, c)`` alone, so the result does not depend on how the chunks are scheduled:
an interrupted run resumes from the chunks already on disk, and ``torchrun --nproc_per_node=N``
ranks each take every N-th chunk, with the same file as one process. Every chunk is written
atomically to ``OUT.parts/``; the final ``OUT`` is written atomically when all are done, and the
parts are removed. A parts folder that holds no part yet (a build that failed before its first
chunk) does not block a build with other settings.

Two layouts of the output. The default, one ``.npz`` (:class:`TrainingSet`), is read whole into
memory. A name ending in ``.shards`` (or ``sharded=True``) writes a folder instead
(:class:`ShardedTrainingSet`, :mod:`nrdf_manifolds.labels.shards`): one shard per chunk, each a
set of plain ``.npy`` columns, with a JSON manifest holding the metadata below, the rows per shard
and the SHA-256 of every file; written atomically (the manifest last, the folder renamed into
place), memory-mapped on reading, so that a training run holds a few shards at a time, not the
set. Its samples and labels are the ``.npz``'s of the same settings, row for row.

A training set carries a SHA-256 over its arrays and metadata (``meta["sha256"]``) and its
invariants are checked on load: unit quaternions, per-joint distances in ``[0, pi/2]`` that are
the distances from each noisy pose to its nearest data pose (recomputed), indices in range.
Files written before the checksum existed load when these invariants hold: they verify every
array the training reads (poses and labels), and such sets take long to rebuild.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Dict, Iterator, List, Mapping, Optional, Sequence, Tuple, Union, cast

import numpy as np
import torch
from tqdm import tqdm

from .._version import __version__
from ..checks import check_array, check_finite
from ..data.mirror import with_mirrored
from ..data.poseset import PoseSet, load_pose_set
from ..data.skeleton import Skeleton
from ..errors import PoseSetError, TrainingSetError
from ..files import arrays_digest, atomic_path, output_lock, read_npz, read_npz_meta, read_text_bounded
from ..math.choices import DEFAULT_POSE_NORM, PoseNorm
from ..math.distance import POSE_NORMS, joint_distance, reduce_joint_distances
from ..math.quaternion import qnormalize, uncenter
from .choices import LABEL_NORMS
from .sampling import METHODS as SAMPLERS
from .sampling import Samples, draw_normalised, sample
from .shards import Shards, epoch_batches, rank_share, write_shards

if TYPE_CHECKING:
    from .knn import PoseIndex

__all__ = [
    "LABEL_NORMS",
    "BuildSettings",
    "ShardedTrainingSet",
    "TrainingSet",
    "TrainingSetError",
    "build_training_set",
    "is_sharded",
    "joint_labels",
    "load_pose_set",
    "load_training_set",
]

_FORMAT = "nrdf_manifolds.TrainingSet"
_FORMAT_VERSION = 1
_ARRAYS = ("noisy", "nearest", "joint_distances", "source", "source_distance")
#: Most samples and chunks a build may ask for (a chunk's bookkeeping is a file; 10**8 samples of
#: the 20-joint body are 32 GB of poses, held in memory by the final merge into one ``.npz``; the
#: sharded layout merges one chunk at a time).
MAX_SAMPLES = 100_000_000
MAX_CHUNKS = 100_000
#: Settings renamed since training sets were first written: old key -> field.
_RENAMED = {"metric": "norm"}


@dataclass(frozen=True)
class BuildSettings:
    """Everything that determines a training set's content (recorded in the file)."""

    samples: int
    sampler: str = "alg1"
    sigma: float = math.pi / 4
    distribution: str = "halfnormal"
    candidates: int = 1000
    #: the pose norm (:data:`~nrdf_manifolds.math.choices.POSE_NORMS`) defining the nearest pose
    #: and the labels; files written before it was named ``norm`` say ``metric``
    #: (:meth:`from_dict` reads both).
    norm: str = DEFAULT_POSE_NORM
    seed: int = 0
    chunk: int = 8192
    #: the nearest-neighbour index over the label poses, a :data:`~nrdf_manifolds.labels.knn.INDEX_PRESETS`
    #: name: ``"exact"`` (FAISS flat, the default) or ``"large"`` (PCA + IVF-SQ8, for millions of poses;
    #: ``benchmarks/scale.py``); the candidates are re-ranked exactly either way.
    index: str = "exact"
    #: also the left-right mirror images of the poses (:func:`~nrdf_manifolds.data.mirror.with_mirrored`):
    #: samples are drawn around both and labelled against both (against the mirror images of a
    #: given ``label_set`` too). Off by default, as in the shipped priors' recipes (the hand has no
    #: left side; ``benchmarks/mirror.py`` measures it on the body).
    mirror: bool = False

    def __post_init__(self) -> None:
        check_finite("samples", self.samples, 1, MAX_SAMPLES, integer=True, error=TrainingSetError)
        if self.sampler not in SAMPLERS:
            raise TrainingSetError(f"unknown sampler {self.sampler!r}; expected one of {SAMPLERS}")
        if self.norm not in POSE_NORMS:
            raise TrainingSetError(f"unknown norm {self.norm!r}; expected one of {POSE_NORMS}")
        check_finite("candidates", self.candidates, 1, 1_000_000, integer=True, error=TrainingSetError)
        check_finite("chunk", self.chunk, 1, MAX_SAMPLES, integer=True, error=TrainingSetError)
        check_finite("seed", self.seed, 0, 2**62, integer=True, error=TrainingSetError)
        check_finite("sigma", self.sigma, 0, 1e6, lo_open=True, error=TrainingSetError)
        from .knn import INDEX_PRESETS  # FAISS: loaded when a build is set up, not on import

        if self.index not in INDEX_PRESETS:
            raise TrainingSetError(f"unknown index={self.index!r}; expected one of {tuple(INDEX_PRESETS)}")
        if self.num_chunks > MAX_CHUNKS:
            raise TrainingSetError(
                f"samples={self.samples} in chunks of chunk={self.chunk} are {self.num_chunks} chunks, more than {MAX_CHUNKS}; use a larger chunk="
            )

    @classmethod
    def from_dict(cls, recorded: Mapping[str, Any]) -> "BuildSettings":
        """The settings a training set records (``meta["settings"]``), old key names included."""
        return cls(**{_RENAMED.get(k, k): v for k, v in recorded.items()})

    @property
    def num_chunks(self) -> int:
        return -(-self.samples // self.chunk)

    def chunk_size(self, c: int) -> int:
        return min(self.chunk, self.samples - c * self.chunk)


def _fingerprint(poses: PoseSet) -> str:
    return hashlib.sha256(poses.quaternions.numpy().tobytes()).hexdigest()[:16]


def _sampler_options(settings: BuildSettings) -> Dict[str, Any]:
    if settings.sampler == "alg1":
        return {"distribution": settings.distribution, "sigma": settings.sigma}
    return {}


def _sample_chunk(data: torch.Tensor, settings: BuildSettings, c: int) -> Samples:
    """Chunk ``c``'s samples around ``data``, which has been through :func:`sample`'s checks and
    renormalisation once for the whole build (:func:`_label_chunks`): the same samples as
    ``sample(data, ...)``, without redoing them over the whole data set for every chunk."""
    gen = torch.Generator().manual_seed(settings.seed * 1_000_003 + c)
    return draw_normalised(data, settings.chunk_size(c), settings.sampler, gen, _sampler_options(settings))


def _label_chunk(index: "PoseIndex", data: torch.Tensor, samples: Samples, settings: BuildSettings) -> Dict[str, np.ndarray]:
    _, nearest = index.query(samples.poses, k=1, candidates=settings.candidates)
    nearest = nearest[:, 0].long()
    per_joint = joint_distance(samples.poses, data[nearest])
    dist = samples.distances if samples.distances is not None else torch.full((len(samples),), float("nan"))
    return {
        "noisy": samples.poses.float().numpy(),
        "nearest": nearest.numpy().astype(np.int64),
        "joint_distances": per_joint.float().numpy(),
        "source": samples.source.numpy().astype(np.int64),
        "source_distance": dist.float().numpy(),
    }


def _parts_dir(out: Path) -> Path:
    return out.with_name(out.name + ".parts")


def _write_json(path: Path, payload: Dict[str, Any]) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(payload, indent=1, sort_keys=True))


def _distributed():
    """``(rank, world, dist)`` under torchrun (gloo), else ``(0, 1, None)``."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1, None
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("gloo")
    return dist.get_rank(), dist.get_world_size(), dist


def _mirrored(poses: PoseSet, what: str) -> PoseSet:
    try:
        return with_mirrored(poses)
    except PoseSetError as e:
        raise TrainingSetError(f"mirror=True: {what}: {e}") from None


def build_training_set(
    poses: Union[PoseSet, str, os.PathLike],
    out: Union[str, os.PathLike],
    settings: BuildSettings,
    *,
    label_set: Union[None, PoseSet, str, os.PathLike, Sequence[Union[PoseSet, str, os.PathLike]]] = None,
    progress: bool = True,
    overwrite: bool = False,
    sharded: Optional[bool] = None,
) -> Optional[Path]:
    """Build (or resume building) a training set; see the module docstring.

    ``sharded`` picks the layout of ``out``: a folder of memory-mapped shards
    (:class:`ShardedTrainingSet`) or one ``.npz`` (:class:`TrainingSet`); ``None`` (the default)
    takes the shards for a name ending in ``.shards``, the ``.npz`` otherwise.

    Samples are drawn around ``poses``; labels are distances to the nearest pose of
    ``label_set`` (default: ``poses`` themselves), or of the union of several sets when it is a
    list. A validation set is built around held-out poses; labelled against the training poses
    alone it measures how well the field reproduces the distance to the finite training set,
    labelled against training and held-out poses together (``label_set=[train, val]``) it
    measures the distance to the data manifold as sampled by all the data, on which held-out
    poses lie at 0 (what a prior that generalises should predict; the shipped priors' cards give
    both).

    Under ``torchrun`` every rank must call this with the same arguments; rank 0 writes ``out``
    and returns its path, the other ranks return ``None``.
    """
    out = Path(out)
    if sharded is None:
        sharded = is_sharded(out)
    rank, world, dist = _distributed()
    around = load_pose_set(poses) if not isinstance(poses, PoseSet) else poses

    def as_set(p):
        return p if isinstance(p, PoseSet) else load_pose_set(p)

    if settings.mirror:
        around = _mirrored(around, "the pose set")
    if label_set is None:
        source = around
    elif isinstance(label_set, (PoseSet, str, os.PathLike)):
        source = as_set(label_set)
    else:
        try:
            source = PoseSet.concatenate([as_set(p) for p in label_set])
        except PoseSetError as e:
            raise TrainingSetError(f"label sets: {e}") from None
    if settings.mirror and label_set is not None:
        source = _mirrored(source, "the label set")
    if around.joint_names != source.joint_names:

        def named(what, given, s):
            return f"{what}{'' if isinstance(given, PoseSet) else f' {given}'} ({s.num_joints} joints: {', '.join(s.joint_names[:3])}...)"

        raise TrainingSetError(
            f"the pose set and the label set have different joints: {named('pose set', poses, around)}, {named('label set', label_set, source)}"
        )
    assert source.reference is not None and around.reference is not None  # PoseSet.__post_init__ replaced None by the identity
    if source.recentered != around.recentered or not torch.allclose(source.reference, around.reference, atol=1e-5):
        raise TrainingSetError(
            "the pose set and the label set are re-centred differently; re-centre both by one reference (PoseSet.recenter)"
        )
    if out.exists() and not overwrite:
        raise TrainingSetError(f"{out} exists; pass overwrite=True to rebuild it")
    # One build per output: a second one on the same out is refused (its parts are the first's).
    with output_lock(out, TrainingSetError, "nrdf make-training-set") if rank == 0 else contextlib.nullcontext():
        return _build(out, sharded, around, source, settings, rank, world, dist, progress)


def _build(
    out: Path, sharded: bool, around: PoseSet, source: PoseSet, settings: BuildSettings, rank: int, world: int, dist: Any, progress: bool
) -> Optional[Path]:
    """The body of :func:`build_training_set` once its inputs are checked and the output is locked."""
    parts = _parts_dir(out)
    meta = {
        "format": _FORMAT,
        "version": _FORMAT_VERSION,
        "settings": asdict(settings),
        "poseset": {
            "fingerprint": _fingerprint(source),
            "joint_names": list(source.joint_names),
            "skeleton": source.skeleton.to_dict(),
            "recentered": source.recentered,
            "split": source.split,
            "clips": len(source.clips),
            "provenance": dict(source.provenance),
            "around": None if around is source else {"fingerprint": _fingerprint(around), "split": around.split},
        },
        "library": f"nrdf-manifolds {__version__}",
    }
    settings_file = parts / "settings.json"
    if rank == 0:
        parts.mkdir(parents=True, exist_ok=True)
        if settings_file.exists() and not any(parts.glob("part-*.npz")):
            settings_file.unlink()  # nothing built under the old settings: nothing to lose
        if settings_file.exists():
            try:
                previous = json.loads(read_text_bounded(settings_file, TrainingSetError))  # bounded: a TrainingSetError is a ValueError
            except (OSError, ValueError, RecursionError):
                previous = None
            if previous != meta:
                raise TrainingSetError(f"{parts} holds parts of a build with other settings or data; delete it to start over")
            # temporary files of a build killed while writing a part or the output (atomic_path's)
            for stale in [*parts.glob(".part-*.tmp"), *out.parent.glob(f".{out.name}.*.tmp"), *out.parent.glob(f".{out.name}.*.old")]:
                shutil.rmtree(stale, ignore_errors=True) if stale.is_dir() else stale.unlink(missing_ok=True)
        else:
            try:
                _write_json(settings_file, meta)
            except BaseException:  # e.g. a full disk: nothing built, so no .parts folder is left either
                shutil.rmtree(parts, ignore_errors=True)
                raise
    if dist is not None:
        dist.barrier()

    try:
        _label_chunks(source, around, parts, settings, rank, world, progress)
    except BaseException:
        if rank == 0 and not any(parts.glob("part-*.npz")):
            shutil.rmtree(parts, ignore_errors=True)  # nothing built: nothing to resume, nothing to block a rerun
        raise
    if dist is not None:
        dist.barrier()
    if rank != 0:
        return None
    data, centres = source.quaternions, around.quaternions
    reference = source.reference
    assert reference is not None  # PoseSet.__post_init__ replaced None by the identity
    if sharded:
        whole = {"clean": data.numpy(), "reference": reference.numpy()}
        if around is not source:
            whole["around"] = centres.numpy()
        write_shards(out, _read_parts(parts, settings), arrays=whole, meta=meta, error=TrainingSetError, overwrite=True)
        shutil.rmtree(parts)
        return out
    merged: Dict[str, List[np.ndarray]] = {k: [] for k in _ARRAYS}
    for c in range(settings.num_chunks):
        with np.load(parts / f"part-{c:05d}.npz", allow_pickle=False) as part:
            for k in _ARRAYS:
                merged[k].append(part[k])
    arrays = {k: np.concatenate(v) for k, v in merged.items()}
    arrays["clean"] = data.numpy()
    arrays["reference"] = reference.numpy()
    if around is not source:
        arrays["around"] = centres.numpy()
    final = {**meta, "sha256": arrays_digest(arrays, meta)}
    arrays["meta"] = np.array(json.dumps(final))
    with atomic_path(out) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
    shutil.rmtree(parts)
    return out


def _read_parts(parts: Path, settings: BuildSettings) -> Iterator[Dict[str, np.ndarray]]:
    """The labelled chunks in order, one in memory at a time (the shards of the sharded layout)."""
    for c in range(settings.num_chunks):
        with np.load(parts / f"part-{c:05d}.npz", allow_pickle=False) as part:
            yield {k: part[k] for k in _ARRAYS}


def _label_chunks(source: PoseSet, around: PoseSet, parts: Path, settings: BuildSettings, rank: int, world: int, progress: bool) -> None:
    """Sample and label this rank's chunks that are not in ``parts`` yet, each written atomically."""
    from .knn import PoseIndex  # FAISS is loaded only when labels are built

    data = source.quaternions
    centres = around.quaternions
    if world > 1:
        import faiss

        faiss.omp_set_num_threads(max(1, (os.cpu_count() or 1) // world))
    index = PoseIndex(data, norm=settings.norm, settings=settings.index)
    mine = [c for c in range(settings.num_chunks) if c % world == rank]
    todo = [c for c in mine if not (parts / f"part-{c:05d}.npz").exists()]
    bar = tqdm(
        total=sum(settings.chunk_size(c) for c in mine),
        initial=sum(settings.chunk_size(c) for c in mine if c not in todo),
        desc=f"labelling samples{f' (rank {rank})' if world > 1 else ''}",
        unit="pose",
        disable=not progress,
    )
    if todo:  # sample()'s checks and renormalisation of the data, once for every chunk
        sample(centres, 0, method=settings.sampler, **_sampler_options(settings))
        centres = qnormalize(centres.detach())
    with bar:
        for c in todo:
            # Any: np.savez's **arrays also matches its allow_pickle: bool, which mypy refuses for arrays
            arrays: Dict[str, Any] = _label_chunk(index, data, _sample_chunk(centres, settings, c), settings)
            with atomic_path(parts / f"part-{c:05d}.npz") as tmp, open(tmp, "wb") as fh:
                np.savez(fh, **arrays)
            bar.update(settings.chunk_size(c))


class _SetFacts:
    """What both layouts derive from their metadata and re-centring (``meta``, ``reference``)."""

    meta: Dict[str, Any]
    reference: torch.Tensor

    @property
    def settings(self) -> BuildSettings:
        return BuildSettings.from_dict(self.meta["settings"])

    @property
    def joint_names(self) -> List[str]:
        return list(self.meta["poseset"]["joint_names"])

    def to_local(self, stored: torch.Tensor) -> torch.Tensor:
        r"""Poses ``(..., K, 4)`` in the set's stored (re-centred) frame -> the BVH rest-frame
        convention a model takes, :math:`r_j \otimes q'_j` (not canonicalised: the sign the
        samples were drawn with is kept)."""
        return uncenter(stored, self.reference, canonical=False)


@dataclass(frozen=True, eq=False)
class TrainingSet(_SetFacts):
    """A built training set (see :func:`build_training_set`).

    Attributes:
        noisy: ``(n, K, 4)`` float32 noisy poses, in the frame of the pose set's stored
            (re-centred, if it was) rotations.
        nearest: ``(n,)`` index into :attr:`clean` of the nearest data pose under the set's ``norm``.
        joint_distances: ``(n, K)`` per-joint geodesic distances to that pose.
        source: ``(n,)`` the pose each sample was drawn around (``-1`` for none), an index into
            :attr:`around`.
        source_distance: ``(n,)`` L2 pose distance to the source (NaN for none).
        clean: ``(N, K, 4)`` the poses labels refer to (the field's data); ``reference (K, 4)``
            their re-centring.
        around: ``(M, K, 4)`` the poses the samples were drawn around: :attr:`clean` itself
            unless the set was built with another ``label_set`` (validation sets).
        meta: settings, pose-set facts (joint names, skeleton, fingerprint) and library version.
    """

    noisy: torch.Tensor
    nearest: torch.Tensor
    joint_distances: torch.Tensor
    source: torch.Tensor
    source_distance: torch.Tensor
    clean: torch.Tensor
    reference: torch.Tensor
    meta: Dict[str, Any]
    around: Optional[torch.Tensor] = None

    def __post_init__(self) -> None:
        if self.around is None:
            object.__setattr__(self, "around", self.clean)

    def __len__(self) -> int:
        return int(self.noisy.shape[0])

    def labels(self, norm: str = "l2") -> torch.Tensor:
        r"""``(n,)`` distance to the nearest data pose under ``norm``, from the stored per-joint
        distances: ``"l2"``, ``"l1"``, ``"mean"`` of the geodesic distances, or ``"chord"``, the
        Euclidean distance of the (sign-aligned) quaternions, :math:`\sqrt{\sum_j (2\sin(d_j/2))^2}`,
        the paper's "w/o dq" ablation."""
        return joint_labels(self.joint_distances, norm)

    @classmethod
    def load(cls, path: Union[str, os.PathLike]) -> "TrainingSet":
        """Read and validate a training set (never unpickles)."""
        path = Path(path)
        arrays = read_npz(path, TrainingSetError, "training set", _ARRAYS + ("clean", "reference", "meta"))
        meta = read_npz_meta(arrays, path, TrainingSetError)
        if meta.get("format") != _FORMAT or meta.get("version") != _FORMAT_VERSION:
            raise TrainingSetError(f"{path}: not a training set of this version ({meta.get('format')!r} v{meta.get('version')})")
        facts = meta.get("poseset")
        if not (
            isinstance(meta.get("settings"), dict)
            and isinstance(facts, dict)
            and isinstance(facts.get("joint_names"), list)
            and isinstance(facts.get("skeleton"), dict)
            and isinstance(facts.get("provenance"), dict)
            and "fingerprint" in facts
        ):
            raise TrainingSetError(f"{path}: corrupted metadata (settings or pose-set facts missing)")
        if "sha256" in meta and arrays_digest({k: v for k, v in arrays.items() if k != "meta"}, meta) != meta["sha256"]:
            raise TrainingSetError(f"{path}: its arrays or metadata were edited (checksum does not match)")
        try:
            BuildSettings.from_dict(meta["settings"])
        except (TypeError, ValueError) as exc:
            raise TrainingSetError(f"{path}: corrupted metadata (settings: {exc})") from None
        numeric = {k: v for k, v in arrays.items() if k != "meta"}
        odd = sorted(k for k, v in numeric.items() if not (np.issubdtype(v.dtype, np.number) or v.dtype == np.bool_))
        if odd:
            raise TrainingSetError(f"{path}: arrays {odd} are not numeric")
        for key, v in numeric.items():  # real floats, integer indices: NaN indices and complex distances are refused here
            check_array(f"{path}: {key}", v, error=TrainingSetError, integer=key in _INDICES, finite=False)
        _check_skeleton(path, facts)
        t: Dict[str, torch.Tensor] = {k: torch.from_numpy(v) for k, v in numeric.items()}
        n, K = (t["noisy"].shape[0] if t["noisy"].dim() else -1), len(facts["joint_names"])
        shapes = {
            "noisy": (n, K, 4),
            "nearest": (n,),
            "joint_distances": (n, K),
            "source": (n,),
            "source_distance": (n,),
            "reference": (K, 4),
        }
        for key, shape in shapes.items():
            if tuple(t[key].shape) != shape:
                raise TrainingSetError(f"{path}: {key} should have shape {shape}, got {tuple(t[key].shape)}")
        if t["clean"].dim() != 3 or t["clean"].shape[1:] != (K, 4):
            raise TrainingSetError(f"{path}: clean should have shape (N, {K}, 4), got {tuple(t['clean'].shape)}")
        if n and (int(t["nearest"].min()) < 0 or int(t["nearest"].max()) >= t["clean"].shape[0]):
            raise TrainingSetError(f"{path}: nearest indices out of range")
        if not bool(torch.isfinite(t["noisy"]).all() and torch.isfinite(t["joint_distances"]).all()):
            raise TrainingSetError(f"{path}: NaN or infinite values in the samples")
        if "around" in t and (t["around"].dim() != 3 or t["around"].shape[1:] != (K, 4)):
            raise TrainingSetError(f"{path}: around should have shape (M, {K}, 4), got {tuple(t['around'].shape)}")
        for key in ("clean", "reference", "around"):
            if key in t and not bool(torch.isfinite(t[key]).all()):
                raise TrainingSetError(f"{path}: NaN or infinite values in {key} (the data poses)")
        problem = _invariant_problem(t)
        if problem:
            raise TrainingSetError(f"{path}: {problem}")
        return cls(meta=meta, **{k: t[k] for k in shapes}, clean=t["clean"], around=t.get("around"))


#: The arrays of a training set that index others.
_INDICES = ("nearest", "source")


def _check_skeleton(path: Path, facts: Dict[str, Any]) -> None:
    """Refuse a pose-set description whose skeleton is not one (training copies it into the checkpoint)."""
    try:
        skeleton = Skeleton.from_dict(facts["skeleton"])
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise TrainingSetError(f"{path}: corrupted metadata (poseset skeleton: {exc})") from None
    missing = [n for n in facts["joint_names"] if not isinstance(n, str) or n not in skeleton.names]
    if missing:
        raise TrainingSetError(f"{path}: corrupted metadata (joint_names not in the skeleton: {missing[:5]})")


def _invariant_problem(t: Dict[str, torch.Tensor]) -> Optional[str]:
    """What is wrong with a training set's arrays (shapes already checked), or ``None``."""
    n, N = t["noisy"].shape[0], t["clean"].shape[0]
    if n == 0 or N == 0:
        return f"empty: {n} samples, {N} data poses"
    for key in ("noisy", "clean", "reference", "around"):
        if key in t:
            off = (torch.linalg.vector_norm(t[key].double(), dim=-1) - 1).abs()
            if off.numel() and float(off.max()) > 1e-3:
                return f"{key} are not unit quaternions ({int((off > 1e-3).sum())} with | |q| - 1 | > 1e-3)"
    d = t["joint_distances"]
    if float(d.min()) < 0 or float(d.max()) > math.pi / 2 + 1e-4:
        return "joint_distances outside [0, pi/2] (the range of a joint's geodesic distance)"
    for start in range(0, n, 1 << 16):  # in blocks: bounded memory on large sets
        rows = slice(start, start + (1 << 16))
        expected = joint_distance(t["noisy"][rows].double(), t["clean"][t["nearest"][rows].long()].double())
        if float((expected - d[rows].double()).abs().max()) > 1e-3:
            return "joint_distances are not the distances from the noisy poses to their nearest data poses (edited?)"
    M = t["around"].shape[0] if "around" in t else N
    src = t["source"]
    if int(src.min()) < -1 or int(src.max()) >= M:
        return f"source indices outside [-1, {M})"
    sd = t["source_distance"]
    if bool((sd[~torch.isnan(sd)] < 0).any()) or bool(torch.isinf(sd).any()):
        return "source_distance must be non-negative (or NaN for no source)"
    return None


#: The row-aligned columns of a sharded training set: dtype and trailing shape (``K`` = joints).
_COLUMNS = {
    "noisy": (np.float32, ("K", 4)),
    "nearest": (np.int64, ()),
    "joint_distances": (np.float32, ("K",)),
    "source": (np.int64, ()),
    "source_distance": (np.float32, ()),
}


def is_sharded(path: Union[str, os.PathLike]) -> bool:
    """Whether ``path`` names a sharded training set: an existing folder, or a name ending in ``.shards``."""
    path = Path(path)
    return path.is_dir() or path.suffix.lower() == ".shards"


def load_training_set(path: Union[str, os.PathLike], *, verify: bool = True) -> Union["TrainingSet", "ShardedTrainingSet"]:
    """:meth:`ShardedTrainingSet.open` for a sharded set (:func:`is_sharded`), else :meth:`TrainingSet.load`."""
    return ShardedTrainingSet.open(path, verify=verify) if is_sharded(path) else TrainingSet.load(path)


class ShardedTrainingSet(_SetFacts):
    """A training set in the sharded layout (module docstring), read with bounded memory.

    The data poses (:attr:`clean`, :attr:`reference`, :attr:`around`, as in :class:`TrainingSet`)
    are in memory; the samples stay on disk, memory-mapped per shard, and are read by
    :meth:`batches` (an epoch's seeded, streamed order), :meth:`subset` (given rows, as an
    in-memory :class:`TrainingSet`) and :meth:`labels` (all labels, 4 bytes a sample).

    Attributes:
        path: the folder.
        shards: the store (:class:`~nrdf_manifolds.labels.shards.Shards`; ``shards.rows`` the samples per shard).
        clean, reference, around, meta: as in :class:`TrainingSet`.
    """

    def __init__(
        self, path: Path, shards: Shards, clean: torch.Tensor, reference: torch.Tensor, around: Optional[torch.Tensor], meta: Dict[str, Any]
    ) -> None:
        self.path = path
        self.shards = shards
        self.clean = clean
        self.reference = reference
        self._around = around
        self.around = clean if around is None else around
        self.meta = meta

    def __len__(self) -> int:
        return len(self.shards)

    @classmethod
    def open(cls, path: Union[str, os.PathLike], *, verify: bool = True) -> "ShardedTrainingSet":
        """Open and validate a sharded training set (never unpickles). ``verify`` checks every
        file's SHA-256 against the manifest (reads the set once); without it only sizes and
        headers are checked. Raises :class:`TrainingSetError` naming an edited, missing or
        mismatched file."""
        path = Path(path)
        store = Shards.open(path, error=TrainingSetError, what="sharded training set", verify=verify)
        meta = store.meta
        if meta.get("format") != _FORMAT or meta.get("version") != _FORMAT_VERSION:
            raise TrainingSetError(f"{path}: not a training set of this version ({meta.get('format')!r} v{meta.get('version')})")
        facts = meta.get("poseset")
        if not (
            isinstance(meta.get("settings"), dict)
            and isinstance(facts, dict)
            and isinstance(facts.get("joint_names"), list)
            and isinstance(facts.get("skeleton"), dict)
            and "fingerprint" in facts
        ):
            raise TrainingSetError(f"{path}: corrupted metadata (settings or pose-set facts missing)")
        try:
            BuildSettings.from_dict(meta["settings"])
        except (TypeError, ValueError) as exc:
            raise TrainingSetError(f"{path}: corrupted metadata (settings: {exc})") from None
        _check_skeleton(path, facts)
        K = len(facts["joint_names"])
        expected = {k: (np.dtype(dt), tuple(K if d == "K" else d for d in shape)) for k, (dt, shape) in _COLUMNS.items()}
        if store.columns != expected:
            raise TrainingSetError(f"{path}: columns {store.columns} should be {expected}")
        if not {"clean", "reference"} <= set(store.array_names):
            raise TrainingSetError(f"{path}: the clean and reference arrays are missing")
        # quaternions: real, finite, no component beyond 1
        t = {
            k: torch.from_numpy(check_array(f"{path}: {k}", store.array(k), error=TrainingSetError, bound=1 + 1e-3))
            for k in store.array_names
        }
        if t["reference"].shape != (K, 4) or t["clean"].dim() != 3 or t["clean"].shape[1:] != (K, 4):
            raise TrainingSetError(
                f"{path}: clean {tuple(t['clean'].shape)} or reference {tuple(t['reference'].shape)} is not (N, {K}, 4), ({K}, 4)"
            )
        if "around" in t and (t["around"].dim() != 3 or t["around"].shape[1:] != (K, 4)):
            raise TrainingSetError(f"{path}: around should have shape (M, {K}, 4), got {tuple(t['around'].shape)}")
        N, M = t["clean"].shape[0], t.get("around", t["clean"]).shape[0]
        if len(store) == 0 or N == 0:
            raise TrainingSetError(f"{path}: empty: {len(store)} samples, {N} data poses")
        for s in range(store.num_shards):  # index ranges, the indices the training follows (8 bytes a sample)
            near, src = store.column(s, "nearest"), store.column(s, "source")
            if len(near) and (int(near.min()) < 0 or int(near.max()) >= N or int(src.min()) < -1 or int(src.max()) >= M):
                raise TrainingSetError(f"{path}: shard {s}: nearest or source indices out of range")
        return cls(path, store, t["clean"], t["reference"], t.get("around"), meta)

    def labels(self, norm: str = "l2") -> torch.Tensor:
        """``(n,)`` float32 labels of every sample under ``norm`` (:meth:`TrainingSet.labels`), computed shard by shard."""
        out = [
            joint_labels(torch.from_numpy(np.array(self.shards.column(s, "joint_distances"))), norm).float()
            for s in range(self.shards.num_shards)
        ]
        return torch.cat(out)

    def subset(self, rows: torch.Tensor) -> "TrainingSet":
        """The samples ``rows (m,)`` (global indices, in that order) as an in-memory :class:`TrainingSet`."""
        got = self.shards.gather(np.asarray(rows, dtype=np.int64), list(_COLUMNS))
        return TrainingSet(
            meta=self.meta,
            clean=self.clean,
            reference=self.reference,
            around=self._around,
            **{k: torch.from_numpy(v) for k, v in got.items()},
        )

    def batches(
        self, *, seed: int, epoch: int, batch_size: int, rank: int = 0, world: int = 1, window: int = 4, drop_last: bool = False
    ) -> Iterator[Tuple[int, Dict[str, torch.Tensor]]]:
        """Epoch ``epoch``'s batches in their seeded order (:func:`~nrdf_manifolds.labels.shards.epoch_batches`):
        ``(rows of the global batch, {column: this rank's rows})``, the columns as in :class:`TrainingSet`
        (stored frame). Every sample comes once per epoch, across the ``world`` ranks (rows
        ``rank::world`` of each global batch); memory: ``window`` shards' row indices and one batch."""
        for ids in epoch_batches(self.shards.rows, seed=seed, epoch=epoch, batch_size=batch_size, window=window, drop_last=drop_last):
            got = self.shards.gather(rank_share(ids, rank, world), list(_COLUMNS))
            yield len(ids), {k: torch.from_numpy(v) for k, v in got.items()}


def joint_labels(joint_distances: torch.Tensor, norm: str) -> torch.Tensor:
    """Labels ``(...)`` from per-joint distances ``(..., K)`` under ``norm`` (:meth:`TrainingSet.labels`)."""
    if norm == "chord":
        return torch.linalg.vector_norm(2 * torch.sin(joint_distances / 2), dim=-1)
    return reduce_joint_distances(joint_distances, cast(PoseNorm, norm))  # which refuses any other norm (InputError)
