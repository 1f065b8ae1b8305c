"""Shipped pose sets and trained priors, derived from the public motion capture named in
``ATTRIBUTION.md``.

They are produced by ``tools/build_pose_sets.py`` in the repository (which runs ``nrdf prepare``); see
``README.md`` and ``ATTRIBUTION.md`` in this folder.
"""
