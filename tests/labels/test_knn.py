"""PoseIndex (FAISS candidates + exact geodesic re-rank) against the exhaustive search, on real poses."""

from __future__ import annotations

import dataclasses
import math
import zipfile
from pathlib import Path

import faiss
import numpy as np
import pytest
import torch

from nrdf_manifolds.data import PoseSet, load_bvh
from nrdf_manifolds.errors import FaissGpuError, IndexFileError, InputError, PoseError, SettingError
from nrdf_manifolds.labels.knn import IndexSettings, PoseIndex, bound_terms, exact_search, search_keys
from nrdf_manifolds.labels.knn.index_file import checksum as index_file_checksum
from nrdf_manifolds.labels.sampling import sample
from nrdf_manifolds.math import joint_distance, pose_distance, random_quaternion
from nrdf_manifolds.math.choices import DEFAULT_POSE_NORM

CLIPS = Path(__file__).resolve().parents[1] / "data" / "clips"
BODY_CLIPS = sorted(CLIPS.glob("dataset-1_*.bvh"))


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _body_poses(path: Path) -> torch.Tensor:
    motion = load_bvh(path)
    idx = [motion.skeleton.index(n) for n in motion.skeleton.prior_joints()]
    return torch.as_tensor(motion.quaternions[:, idx])


def _recall(found: torch.Tensor, reference: torch.Tensor) -> float:
    """Share of queries whose distance equals the exhaustive search's (ties may pick other poses)."""
    return float((found == reference).all(-1).float().mean())


@pytest.fixture(scope="module")
def poses() -> torch.Tensor:
    """The shipped body clips, (333, 20, 4) float32; UpperLeg_L/R have |w| < 0.2 in every frame."""
    return torch.cat([_body_poses(p) for p in BODY_CLIPS])


@pytest.fixture(scope="module")
def queries(poses) -> torch.Tensor:
    return sample(poses, 1000, generator=torch.Generator().manual_seed(0)).poses  # alg1, sigma pi/4


@pytest.fixture(scope="module")
def reference(poses, queries):
    return {m: exact_search(poses, queries, 5, norm=m) for m in ("l1", "l2", "mean")}


@pytest.fixture(scope="module")
def train_poses() -> torch.Tensor:
    """bandai-1's training split, 24,128 poses: the shipped ``body-train`` set's BVH-convention
    rotations (the raw clips' to within 5e-4 rad, ``tests/data/test_poseset.py``)."""
    return PoseSet.from_asset("body-train").local_quaternions()


# ---------------------------------------------------------------------------------- keys
def test_qqT_keys_measure_sine_squared_and_ignore_signs(poses):
    p, q = poses[:50].double(), random_quaternion(50, 20, generator=torch.Generator().manual_seed(1)).double()
    key = (search_keys(p) - search_keys(q)).double().pow(2).sum(-1)
    assert torch.allclose(key, 2 * joint_distance(p, q).sin().pow(2).sum(-1), atol=1e-5)
    signs = torch.where(torch.rand(50, 20, 1) < 0.5, -1.0, 1.0).double()
    assert torch.equal(search_keys(p * signs), search_keys(p))
    assert search_keys(p, "raw").shape == (50, 80) and search_keys(p).shape == (50, 200)


# ---------------------------------------------------------------------------------- search
@pytest.mark.parametrize("norm", ["l1", "l2", "mean"])
def test_index_matches_the_exhaustive_search(poses, queries, reference, norm):
    index = PoseIndex(poses, norm=norm)
    d, i = index.query(queries, k=5)
    ref_d, ref_i = reference[norm]
    assert d.shape == (1000, 5) and i.dtype == torch.int64
    assert torch.equal(d, ref_d)  # N < candidates: every pose is re-ranked, bit for bit
    assert torch.equal(pose_distance(queries[:, None], poses[i], norm), d)
    # With 50 candidates of 333 poses the re-rank still finds the nearest almost always.
    d50, _, certified = index.query(queries, k=1, candidates=50, return_certified=True)
    assert _recall(d50, ref_d[:, :1]) >= (0.995 if norm != "l2" else 0.999)
    assert torch.equal(d50[certified], ref_d[certified, :1])  # the certificate never lies
    if norm == "l2":
        assert certified.float().mean() > 0.9


@pytest.mark.slow
def test_index_matches_the_exhaustive_search_on_the_training_set(train_poses):
    queries = sample(train_poses, 300, generator=torch.Generator().manual_seed(2)).poses
    ref_d, _ = exact_search(train_poses, queries, 1, norm="l1")
    index = PoseIndex(train_poses, norm="l1")  # qqT keys, 1000 candidates
    d, i = index.query(queries)
    assert len(train_poses) > 20000
    assert _recall(d, ref_d) >= 0.999
    found = d == ref_d
    assert torch.equal(d[found], ref_d[found])
    d_l2, _, certified = index.query(queries, norm="l2", return_certified=True)
    assert certified.float().mean() > 0.95
    assert _recall(d_l2, exact_search(train_poses, queries, 1, norm="l2")[0]) >= 0.999


def test_flipping_any_joint_of_a_query_returns_the_same_neighbour(poses, queries):
    index = PoseIndex(poses)
    coin = torch.rand(queries.shape[:2] + (1,), generator=torch.Generator().manual_seed(3))
    signs = torch.where(coin < 0.5, -1.0, 1.0)
    for candidates in (10, 1000):
        d, i = index.query(queries, candidates=candidates)
        d_flip, i_flip = index.query(queries * signs, candidates=candidates)
        assert torch.equal(i, i_flip) and torch.equal(d, d_flip)


def test_raw_quaternion_keys_miss_neighbours_across_w_zero(poses, queries, reference):
    # The data's UpperLeg joints straddle w = 0 (stored with w >= 0), so a nearby rotation can be
    # stored as the far antipode: raw keys rank it low and more candidates do not save them.
    assert (poses[:, [12, 16], 0].abs() < 0.2).all()
    ref_d = reference["l1"][0][:, :1]
    recall = {}
    for feats in ("qqT", "raw"):
        index = PoseIndex(poses, norm="l1", features=feats)
        recall[feats] = [_recall(index.query(queries, candidates=c)[0], ref_d) for c in (10, 50, 100)]
    for qqT, raw in zip(recall["qqT"], recall["raw"]):
        assert raw < qqT - 0.05, recall
    assert recall["qqT"][-1] >= 0.999


def test_exact_query_and_approximate_indexes(poses, queries, reference):
    ref_d, ref_i = reference["l1"]
    d, i = PoseIndex(poses, norm="l1").query(queries, k=5, exact=True)
    assert torch.equal(d, ref_d)
    # An IVF index probing one list returns fewer candidates than asked for some queries;
    # those fall back to the exhaustive search, so nothing is infinite or missing.
    ivf = PoseIndex(poses, norm="l1", factory="IVF16,Flat", nprobe=1)
    d_ivf, i_ivf = ivf.query(queries, k=5, candidates=100)
    assert torch.isfinite(d_ivf).all() and (i_ivf >= 0).all()
    assert (d_ivf >= ref_d - 1e-6).all()
    hnsw = PoseIndex(poses, factory="HNSW16", norm="l2")
    d_h, _ = hnsw.query(queries, candidates=200)
    assert _recall(d_h, reference["l2"][0][:, :1]) > 0.95


def test_exact_search_chunks_agree(poses, queries):
    a = exact_search(poses, queries[:40], 3, norm="l2")
    b = exact_search(poses, queries[:40], 3, norm="l2", chunk=7)
    assert torch.equal(a[0], b[0])
    d64, _ = exact_search(poses.double(), queries[:40].double(), 3, norm="l2")
    assert torch.allclose(d64, a[0].double(), atol=1e-5)


# ---------------------------------------------------------------------------------- persistence
def test_save_load_round_trip(tmp_path, poses, queries):
    index = PoseIndex(poses, norm="l2", features="qqT")
    path = index.save(tmp_path / "sub" / "index.npz")
    assert path.is_file() and [p.name for p in path.parent.iterdir()] == ["index.npz"]  # no temp left
    loaded = PoseIndex.load(path)
    settings = (loaded.norm, loaded.features, loaded.factory, len(loaded), loaded.K)
    assert settings == ("l2", "qqT", "Flat", 333, 20)
    assert torch.equal(loaded.poses, index.poses)
    for a, b in zip(index.query(queries, k=3, candidates=50), loaded.query(queries, k=3, candidates=50)):
        assert torch.equal(a, b)
    with np.load(path, allow_pickle=False) as data:  # plain arrays only
        assert {"poses", "faiss", "checksum"} <= set(data.files)
    ivf = PoseIndex(poses, factory="IVF8,Flat", nprobe=3, features="raw")
    loaded_ivf = PoseIndex.load(ivf.save(tmp_path / "ivf.npz"))
    assert (loaded_ivf.nprobe, loaded_ivf.features) == (3, "raw")
    before, after = (x.query(queries[:50], candidates=20)[0] for x in (ivf, loaded_ivf))
    assert torch.equal(before, after)


def test_corrupted_files_raise_clear_errors(tmp_path, poses):
    path = PoseIndex(poses).save(tmp_path / "index.npz")
    blob = path.read_bytes()
    with pytest.raises(FileNotFoundError, match="no PoseIndex file"):
        PoseIndex.load(tmp_path / "missing.npz")
    (tmp_path / "truncated.npz").write_bytes(blob[: len(blob) // 2])
    with pytest.raises(IndexFileError, match="truncated.npz: not a readable PoseIndex"):
        PoseIndex.load(tmp_path / "truncated.npz")
    flipped = bytearray(blob)
    flipped[len(blob) // 3] ^= 0xFF
    (tmp_path / "flipped.npz").write_bytes(bytes(flipped))
    with pytest.raises(IndexFileError, match="flipped.npz"):
        PoseIndex.load(tmp_path / "flipped.npz")
    (tmp_path / "text.npz").write_text("not an index")
    with pytest.raises(IndexFileError, match="not a readable"):
        PoseIndex.load(tmp_path / "text.npz")
    # A well-formed archive whose contents were changed: the checksum catches it.
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["poses"] = arrays["poses"][::-1].copy()
    np.savez(tmp_path / "edited.npz", **arrays)
    with pytest.raises(IndexFileError, match="checksum"):
        PoseIndex.load(tmp_path / "edited.npz")
    del arrays["faiss"]
    np.savez(tmp_path / "partial.npz", **arrays)
    with pytest.raises(IndexFileError, match=r"partial.npz: not a PoseIndex file, missing arrays \['faiss'"):
        PoseIndex.load(tmp_path / "partial.npz")
    assert issubclass(IndexFileError, ValueError)
    with zipfile.ZipFile(path) as zf:
        assert "checksum.npy" in zf.namelist()


# ---------------------------------------------------------------------------------- bad input
def test_bad_input_is_named(poses, queries):
    index = PoseIndex(poses)
    with pytest.raises(PoseError, match=r"K=20, 4\).*\(10, 21, 4\)"):
        index.query(random_quaternion(10, 21))
    with pytest.raises(PoseError, match="queries"):
        index.query(queries[0])
    with pytest.raises(PoseError, match="non-unit"):
        index.query(2 * queries)
    with pytest.raises(PoseError, match=r"\(5, 20, 3\)"):
        PoseIndex(torch.randn(5, 20, 3))
    with pytest.raises(PoseError, match="NaN"):
        PoseIndex(torch.full((5, 20, 4), math.nan))
    with pytest.raises(ValueError, match="exceeds"):
        index.query(queries, k=334)
    with pytest.raises(ValueError, match="norm"):
        PoseIndex(poses, norm="linf")
    with pytest.raises(ValueError, match="features"):
        PoseIndex(poses, features="euler")
    with pytest.raises(ValueError, match="factory"):
        PoseIndex(poses, factory="NotAnIndex")
    with pytest.raises(ValueError, match="candidates"):
        index.query(queries, candidates=0)
    with pytest.raises(PoseError, match="queries"):
        exact_search(poses, random_quaternion(3, 19), 1)


# ---------------------------------------------------------------------------------- large databases
@pytest.fixture(scope="module")
def body_slice() -> torch.Tensor:
    """Every second pose of the shipped body training set: 12,064 real poses, (N, 20, 4) float32."""
    return PoseSet.from_asset("body-train").quaternions[::2].float().contiguous()


@pytest.fixture(scope="module")
def body_queries(body_slice):
    return sample(body_slice, 300, generator=torch.Generator().manual_seed(4)).poses  # alg1, sigma pi/4


@pytest.fixture(scope="module")
def body_reference(body_slice, body_queries):
    return exact_search(body_slice, body_queries, 1, norm="l2")[0]


def test_the_default_index_is_the_flat_one_under_the_default_norm(poses, queries, reference):
    index = PoseIndex(poses)
    assert index.norm == DEFAULT_POSE_NORM == "l2"  # the training-set build's labels
    assert torch.equal(exact_search(poses, queries, 5)[0], reference["l2"][0])
    assert index.settings == IndexSettings() == IndexSettings.preset("exact") and index.factory == "Flat"
    assert index.is_flat and index.device == torch.device("cpu")
    assert PoseIndex(poses, factory="IVF8,Flat", nprobe=2).settings == IndexSettings(factory="IVF8,Flat", nprobe=2)


def test_metric_is_the_deprecated_name_of_norm(poses, queries):
    with pytest.warns(DeprecationWarning, match="norm="):
        index = PoseIndex(poses, metric="l1")
    with pytest.warns(DeprecationWarning, match="norm="):
        d_old = index.query(queries[:20], metric="mean")[0]
    assert index.norm == "l1" and torch.equal(d_old, index.query(queries[:20], norm="mean")[0])
    with pytest.raises(InputError, match="norm='l2' and metric='l1'"), pytest.warns(DeprecationWarning):
        exact_search(poses, queries[:5], 1, norm="l2", metric="l1")


def test_nlist_follows_the_size_rule():
    sizes = {333: 8, 12064: 256, 24128: 512, 241280: 1024, 2412800: 4096}
    assert {n: IndexSettings.preset("large").resolve(n).nlist for n in sizes} == sizes
    assert IndexSettings.preset("large").factory_string(241280) == "PCA80,IVF1024,SQ8"
    assert IndexSettings.preset("large-sq8").factory_string(241280) == "IVF1024,SQ8"
    assert IndexSettings.preset("large-flat").factory_string(241280) == "IVF1024,Flat"
    assert IndexSettings(factory="IVF{nlist},Flat", nlist=64).factory_string(10**6) == "IVF64,Flat"


@pytest.mark.slow  # trains IVF indexes (seconds each)
@pytest.mark.parametrize("preset", ["large", "large-sq8", "large-flat"])
def test_large_index_matches_the_exhaustive_search(body_slice, body_queries, body_reference, preset):
    # 12k real poses, 256 lists, 64 probed (a quarter of the keys scanned): benchmarks/scale.py
    # measures recall@1 = 1.000 / 1.000 / 0.999 with 64 probes on 1000 queries at 24k, 241k and
    # 2.4M poses (512 to 4096 lists: smaller shares scanned than here); 0.99 leaves three misses
    # of these 300 queries, the share that 16 probes of 4096 lists lose (0.991).
    index = PoseIndex(body_slice, norm="l2", settings=preset)
    assert index.settings.nlist == 256 and index.factory == IndexSettings.preset(preset).factory_string(len(body_slice))
    assert not index.is_flat
    d, i = index.query(body_queries)
    assert _recall(d, body_reference) >= 0.99
    assert (d >= body_reference - 1e-6).all()  # never nearer than the nearest pose
    assert torch.equal(pose_distance(body_queries[:, None], body_slice[i], "l2"), d)
    if preset == "large-flat":  # probing every list, an IVF-Flat index proposes the flat index's candidates
        index._ivf.nprobe = index.settings.nlist
        assert _recall(index.query(body_queries, candidates=200)[0], body_reference) == 1.0


def test_chunked_build_gives_the_same_index(poses):
    for settings in ("exact", IndexSettings(factory="IVF{nlist},SQ8", nlist=4, train_size=200, seed=3)):
        whole = PoseIndex(poses, settings=settings)
        chunked = PoseIndex(poses, settings=settings, build_chunk=50)
        assert np.array_equal(faiss.serialize_index(whole._index), faiss.serialize_index(chunked._index))
    other_seed = PoseIndex(poses, settings=IndexSettings(factory="IVF{nlist},SQ8", nlist=4, train_size=200, seed=4))
    assert not np.array_equal(faiss.serialize_index(whole._index), faiss.serialize_index(other_seed._index))


def test_index_settings_are_saved_and_reloaded(tmp_path, poses, queries):
    settings = IndexSettings(factory="IVF{nlist},SQ8", nprobe=3, train_size=300, seed=5)
    index = PoseIndex(poses, norm="l2", settings=settings)
    assert index.settings == dataclasses.replace(settings, nlist=8)
    loaded = PoseIndex.load(index.save(tmp_path / "ivf.npz"))
    assert loaded.settings == index.settings and loaded.factory == "IVF8,SQ8" and loaded._ivf.nprobe == 3
    for a, b in zip(index.query(queries, k=2, candidates=40), loaded.query(queries, k=2, candidates=40)):
        assert torch.equal(a, b)
    # a version 1 file (written before the settings were saved) still loads
    with np.load(tmp_path / "ivf.npz", allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files if k not in ("factory_template", "nlist", "train_size", "seed")}
    arrays["version"] = np.array(1, dtype=np.int64)
    arrays["checksum"] = np.array(index_file_checksum(arrays))
    np.savez(tmp_path / "v1.npz", **arrays)
    old = PoseIndex.load(tmp_path / "v1.npz")
    assert old.settings == IndexSettings(factory="IVF8,SQ8", nprobe=3) and old.factory == "IVF8,SQ8"
    assert torch.equal(old.query(queries, candidates=40)[0], index.query(queries, candidates=40)[0])
    arrays["version"] = np.array(2, dtype=np.int64)  # version 2 without its settings: refused by name
    arrays["checksum"] = np.array(index_file_checksum(arrays))
    np.savez(tmp_path / "v2.npz", **arrays)
    with pytest.raises(IndexFileError, match=r"version 2 file, missing arrays \['factory_template'"):
        PoseIndex.load(tmp_path / "v2.npz")


def test_a_cuda_request_searches_on_the_gpu_or_errors_clearly(tmp_path, poses, queries):
    path = PoseIndex(poses).save(tmp_path / "index.npz")
    if hasattr(faiss, "StandardGpuResources") and faiss.get_num_gpus() > 0:
        # a GPU build of FAISS with a device: the same neighbours as on the CPU
        on_gpu = PoseIndex(poses, device="cuda")
        assert torch.equal(on_gpu.query(queries, candidates=40)[1], PoseIndex(poses).query(queries, candidates=40)[1])
    else:
        with pytest.raises(FaissGpuError, match=r"'cuda' requested, but the installed FAISS .* no GPU support.*faiss-gpu"):
            PoseIndex(poses, device="cuda")
        with pytest.raises(FaissGpuError, match="'cuda:1' requested"):
            PoseIndex.load(path, device="cuda:1")
    assert issubclass(FaissGpuError, RuntimeError)
    assert PoseIndex.load(path, device="cpu").device == torch.device("cpu")


def test_bad_settings_are_named(poses):
    for bad, match in [
        (dict(nprobe=0), "nprobe must be an integer >= 1"),
        (dict(nlist=2.5, factory="IVF{nlist},Flat"), "nlist must be an integer"),
        (dict(train_size=-1), "train_size"),
        (dict(seed=-1), "seed"),
        (dict(factory=""), "factory must be a non-empty"),
        (dict(factory="IVF{n},Flat"), r"placeholders \['n'\]"),
        (dict(nlist=64), r"factory 'Flat' has no \{nlist\} placeholder"),
    ]:
        with pytest.raises(SettingError, match=match):
            IndexSettings(**bad)
    with pytest.raises(SettingError, match=r"unknown index preset 'huge'; expected one of \('exact', 'large', 'large-sq8', 'large-flat'\)"):
        PoseIndex(poses, settings="huge")
    with pytest.raises(SettingError, match="not both"):
        PoseIndex(poses, settings="large", nprobe=4)
    with pytest.raises(SettingError, match="settings must be an IndexSettings"):
        PoseIndex(poses, settings={"factory": "Flat"})
    with pytest.raises(SettingError, match="device 'tpu'"):
        PoseIndex(poses, device="tpu")
    with pytest.raises(SettingError, match="build_chunk"):
        PoseIndex(poses, build_chunk=0)
    with pytest.raises(SettingError, match="64 lists but trains on 50 keys"):
        PoseIndex(poses, settings=IndexSettings(factory="IVF{nlist},Flat", nlist=64, train_size=50))
    with pytest.raises(ValueError, match="FAISS cannot build factory 'IVF8,Nonsense'"):
        PoseIndex(poses, factory="IVF8,Nonsense")


# ---------------------------------------------------------------------------------- pruned re-rank
@pytest.mark.parametrize("factory", ["Flat", "IVF8,Flat", "IVF8,SQ8", "PCA40,IVF8,SQ8", "HNSW16", "PCAW40,IVF8,SQ8"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_pruned_rerank_equals_the_full_rerank(poses, queries, factory, dtype):
    k = 3 if dtype == torch.float64 else 1  # the k-th best of the first candidates bounds the rest, for k = 1 and k > 1
    index = PoseIndex(poses.to(dtype), norm="l2", factory=factory, nprobe=4)
    # PCAW whitens (stretches directions): its key distances bound nothing, so nothing is pruned.
    assert (index._bound is None) == (factory == "PCAW40,IVF8,SQ8")
    pruned = index.query(queries, k=k, candidates=200)
    full = index.query(queries, k=k, candidates=200, prune=False)
    assert torch.equal(pruned[0], full[0])
    assert (pruned[1] == full[1]).float().mean() >= 0.99  # ties (duplicate frames) may pick another pose
    assert pruned[0].dtype == dtype and torch.isfinite(pruned[0]).all()


def test_bound_terms_bound_the_key_distances(poses, queries):
    keys, qkeys = search_keys(poses).numpy(), search_keys(queries[:50]).numpy()
    true = ((qkeys[:, None] - keys[None]) ** 2).sum(-1)  # (50, N) exact squared key distances
    for factory in ("IVF8,SQ8", "PCA40,IVF8,SQ8", "PCA40,IVF8,Flat", "IVF8,SQ4"):
        index = PoseIndex(poses, norm="l2", factory=factory, nprobe=8)
        terms = index._bound.numpy()
        assert terms.shape == (len(poses), 2) and (terms >= 0).all() and terms[:, 0].max() < 0.5
        assert (terms[:, 1] > 0).all() == factory.startswith("PCA")  # a PCA drops a part of every key
        assert (terms[:, 0] > 0).all() == factory.endswith(("SQ8", "SQ4"))  # quantised codes
        d, cand = index._index.search(qkeys, len(poses))  # every key, as the index measures it
        found = np.take_along_axis(true, cand, 1)
        dropped = bound_terms(index._index, qkeys)[:, 1]
        lower = np.maximum(np.sqrt(np.maximum(d, 0)) - terms[cand, 0], 0) ** 2 + (dropped[:, None] - terms[cand, 1]) ** 2
        assert (lower <= found * (1 + 1e-5) + 1e-5).all(), factory
    assert PoseIndex(poses, features="raw")._bound is None  # raw keys' sign flips break the bound


def test_bound_terms_are_saved_and_measured_again_for_older_files(tmp_path, poses, queries):
    index = PoseIndex(poses, norm="l2", settings=IndexSettings(factory="PCA60,IVF{nlist},SQ8", nprobe=3, train_size=300))
    path = index.save(tmp_path / "ivf.npz")
    assert torch.equal(PoseIndex.load(path)._bound, index._bound)
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files if k != "bound_terms"}
    arrays["version"] = np.array(2, dtype=np.int64)
    arrays["checksum"] = np.array(index_file_checksum(arrays))
    np.savez(tmp_path / "v2.npz", **arrays)
    old = PoseIndex.load(tmp_path / "v2.npz")
    assert torch.equal(old._bound, index._bound)
    assert torch.equal(old.query(queries, candidates=40)[0], index.query(queries, candidates=40)[0])
    for bad, match in [
        (None, "missing array 'bound_terms'"),
        (-index._bound.numpy(), "non-negative float32"),
        (index._bound.numpy()[:5], r"\(333, 2\) non-negative"),
    ]:
        broken = {**arrays, "version": np.array(3, dtype=np.int64)}
        if bad is not None:
            broken["bound_terms"] = bad
        broken["checksum"] = np.array(index_file_checksum(broken))
        np.savez(tmp_path / "bad.npz", **broken)
        with pytest.raises(IndexFileError, match=match):
            PoseIndex.load(tmp_path / "bad.npz")


def test_the_cli_offers_every_index_preset():
    from nrdf_manifolds.cli.make_training_set import INDEX_CHOICES
    from nrdf_manifolds.labels.knn import INDEX_PRESETS

    assert INDEX_CHOICES == tuple(INDEX_PRESETS)


def test_the_large_preset_needs_eight_joints():
    few = random_quaternion(2000, 6, generator=torch.Generator().manual_seed(0))  # 60 key dimensions < PCA80
    with pytest.raises(SettingError, match=r"'PCA80,IVF32,SQ8' projects the keys on 80 axes, but 6 joints have 60 qqT key dimensions"):
        PoseIndex(few, settings="large")
