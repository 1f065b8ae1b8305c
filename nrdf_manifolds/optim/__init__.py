"""Optimisers on the product-quaternion manifold: RDFGrad (paper Eq. 8)."""

from .rdfgrad import RDFGrad

__all__ = ["RDFGrad"]
