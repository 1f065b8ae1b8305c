"""``python -m nrdf_manifolds.cli`` is the ``nrdf`` command."""

import sys

from . import main

sys.exit(main())
