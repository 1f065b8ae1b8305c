"""Maintainer scripts that rebuild the assets shipped inside the package (not installed)."""
