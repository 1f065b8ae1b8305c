"""The FAISS index behind a :class:`~nrdf_manifolds.labels.knn.PoseIndex`: :class:`IndexSettings`
(its type, parameters and training) and the named presets :data:`INDEX_PRESETS` (the
package docstring says how each was chosen)."""

from __future__ import annotations

import dataclasses
import math
import re
from typing import Dict, Optional

from ...checks import check_finite
from ...errors import SettingError

__all__ = ["INDEX_PRESETS", "IndexSettings", "nlist_rule"]


def nlist_rule(n: int) -> int:
    """The default number of inverted lists for ``n`` keys: the largest power of two at most
    ``4 sqrt(n)``, and at most ``n / 39`` (FAISS's minimum of 39 training keys per list), at least 1."""
    target = max(1.0, min(4.0 * math.sqrt(n), n / 39.0))
    return 1 << int(math.floor(math.log2(target)))


@dataclasses.dataclass(frozen=True)
class IndexSettings:
    """The FAISS index behind a :class:`PoseIndex`: its type, its parameters and how it is trained.

    Attributes:
        factory: FAISS ``index_factory`` string over the keys, optionally with an ``{nlist}``
            placeholder: ``"Flat"`` (``IndexFlatL2``: exact candidates, the default),
            ``"IVF{nlist},Flat"``, ``"IVF{nlist},SQ8"`` (8-bit scalar-quantised keys, 1/4 of the
            memory), ``"IVF{nlist},PQ50"``, ``"HNSW32"`` ...
        nlist: inverted lists of an ``{nlist}`` factory; ``None``: chosen from the number of
            poses ``N`` when the index is built (the largest power of two at most ``4 sqrt(N)``
            and at most ``N / 39``). Only with an ``{nlist}`` factory.
        nprobe: lists an IVF index probes per query; ``None``: 32.
        ef_search: HNSW search breadth; raised to ``candidates`` at query time (HNSW returns at
            most ``efSearch`` results).
        train_size: keys the index is trained on (IVF k-means, SQ ranges, PQ codebooks), drawn
            without replacement from the poses with ``seed``; ``None``: ``64 nlist`` for an IVF
            index, 262,144 otherwise, at most ``N``. Indexes that need no training ignore it.
        seed: seed of the training sample and of FAISS's k-means.

    :meth:`PoseIndex.settings` returns them resolved (``nlist`` filled in) and they are saved
    with the index. ``IndexSettings.preset(name)`` gives the named ones of :data:`INDEX_PRESETS`.
    """

    factory: str = "Flat"
    nlist: Optional[int] = None
    nprobe: Optional[int] = None
    ef_search: Optional[int] = None
    train_size: Optional[int] = None
    seed: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.factory, str) or not self.factory.strip():
            raise SettingError(f"factory must be a non-empty FAISS index_factory string, got {self.factory!r}")
        bad = set(re.findall(r"\{([^}]*)\}", self.factory)) - {"nlist"}
        if bad:
            raise SettingError(f"factory {self.factory!r} has placeholders {sorted(bad)}; only {{nlist}} is filled in")
        for name in ("nlist", "nprobe", "ef_search", "train_size"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, check_finite(name, value, 1, integer=True))
        object.__setattr__(self, "seed", check_finite("seed", self.seed, 0, integer=True))
        if self.nlist is not None and not self.templated:
            raise SettingError(
                f"nlist = {self.nlist} given, but factory {self.factory!r} has no {{nlist}} placeholder "
                "(write e.g. 'IVF{nlist},Flat', or put the number in the factory string)"
            )

    @property
    def templated(self) -> bool:
        """Whether :attr:`factory` has an ``{nlist}`` placeholder."""
        return "{nlist}" in self.factory

    @classmethod
    def preset(cls, name: str) -> "IndexSettings":
        """The preset ``name`` of :data:`INDEX_PRESETS` (``"exact"``, ``"large"``, ``"large-sq8"``, ``"large-flat"``)."""
        try:
            return INDEX_PRESETS[name]
        except (KeyError, TypeError):
            raise SettingError(f"unknown index preset {name!r}; expected one of {tuple(INDEX_PRESETS)}") from None

    def resolve(self, n: int) -> "IndexSettings":
        """These settings for ``n`` poses: ``nlist`` chosen if it was left to the rule."""
        if self.templated and self.nlist is None:
            return dataclasses.replace(self, nlist=nlist_rule(n))
        return self

    def factory_string(self, n: int) -> str:
        """The FAISS ``index_factory`` string for ``n`` poses (the placeholder filled in)."""
        nlist = self.resolve(n).nlist
        return self.factory.replace("{nlist}", str(nlist)) if self.templated else self.factory

    def to_dict(self) -> Dict[str, object]:
        return dataclasses.asdict(self)


#: Named index settings. ``"exact"`` (the default): the flat index, exact candidates, certifiable.
#: ``"large"``: ``PCA80,IVF{nlist},SQ8``, nprobe 64, for databases of millions of poses (at least
#: 8 joints: 80 key dimensions): the keys' 80 principal axes in 8 bits, measured the fastest of the
#: presets at 2.4M poses at the same recall@1 (``benchmarks/scale.py``, docs/results/scale.md).
#: ``"large-sq8"``: ``IVF{nlist},SQ8``, every key dimension in 8 bits (a quarter of the float32
#: keys' memory), as accurate as ``"large-flat"`` (``IVF{nlist},Flat``, full-precision keys) and
#: faster. 64 probes each, because 32 lost recall@1 at 2.4M poses (0.997).
INDEX_PRESETS: Dict[str, IndexSettings] = {
    "exact": IndexSettings(),
    "large": IndexSettings(factory="PCA80,IVF{nlist},SQ8", nprobe=64),
    "large-sq8": IndexSettings(factory="IVF{nlist},SQ8", nprobe=64),
    "large-flat": IndexSettings(factory="IVF{nlist},Flat", nprobe=64),
}
