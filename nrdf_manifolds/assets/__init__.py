"""Shipped pose sets and trained priors, derived from the public motion capture named in
``ATTRIBUTION.md``.

They are produced by :mod:`nrdf_manifolds.assets.build` (which runs ``nrdf prepare``); see
``README.md`` and ``ATTRIBUTION.md`` in this folder.
"""
