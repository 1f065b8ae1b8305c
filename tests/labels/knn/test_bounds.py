"""The key-distance bounds of the pruned re-rank and of the certificate are lower bounds of the exact
pose distances, on real poses, for a quantised index behind a PCA (the case with both terms)."""

from __future__ import annotations

import faiss
import torch

from nrdf_manifolds.data import PoseSet
from nrdf_manifolds.labels.knn.bounds import bound_terms, certificate_bound, dropped_lengths, key_slack, pruning_bound, search_space
from nrdf_manifolds.labels.knn.keys import search_keys
from nrdf_manifolds.labels.sampling import sample
from nrdf_manifolds.math.distance import pose_distance


def test_the_pruning_bound_never_exceeds_the_l2_distance():
    poses = PoseSet.from_asset("body-train").local_quaternions()[::40]  # 604 poses, 20 joints
    queries = sample(poses, 200, generator=torch.Generator().manual_seed(5)).poses
    keys = search_keys(poses).numpy()
    index = faiss.index_factory(keys.shape[1], "PCA60,IVF4,SQ8", faiss.METRIC_L2)
    index.train(keys)
    index.add(keys)
    faiss.extract_index_ivf(index).nprobe = 4
    terms = torch.from_numpy(bound_terms(index, keys))
    assert bool((terms[:, 0] > 0).any()) and bool((terms[:, 1] > 0).any())  # SQ8 rounding and PCA residuals
    qkeys = search_keys(queries).numpy()
    key_d, cand = (torch.from_numpy(a) for a in index.search(qkeys, 50))
    transforms = search_space(index)[0]
    dropped = torch.from_numpy(dropped_lengths(transforms, qkeys))
    bound = pruning_bound(key_d, terms[cand], dropped, key_slack(20))
    exact = pose_distance(queries[:, None].double(), poses[cand].double(), "l2")
    assert bool((bound <= exact + 1e-6).all())
    assert float((bound / exact).median()) > 0.5  # and tight enough to prune


def test_the_certificate_bounds_every_pose_beyond_the_candidates():
    poses = PoseSet.from_asset("body-train").local_quaternions()[::40]
    queries = sample(poses, 100, generator=torch.Generator().manual_seed(6)).poses
    keys = search_keys(poses).numpy()
    flat = faiss.IndexFlatL2(keys.shape[1])
    flat.add(keys)
    key_d, cand = (torch.from_numpy(a) for a in flat.search(search_keys(queries).numpy(), 30))
    for norm in ("l1", "l2", "mean"):
        bound = certificate_bound(key_d[:, -1], key_slack(20), norm, 20)
        everything = pose_distance(queries[:, None].double(), poses[None].double(), norm)  # (Q, N)
        outside = everything.scatter(1, cand, float("inf")).min(1).values
        assert bool((bound <= outside + 1e-9).all()), norm
