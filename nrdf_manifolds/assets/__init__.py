"""Shipped pose sets (and, later, trained priors), derived from ``../shared/data``.

They are produced by :mod:`nrdf_manifolds.assets.build` (which runs ``nrdf prepare``); see
``README.md`` and ``ATTRIBUTION.md`` in this folder.
"""
