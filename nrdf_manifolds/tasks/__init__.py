"""Downstream uses of a prior: pose generation (paper Sec. 4.2 / 5.2) and inverse kinematics (Sec. 5.3).

Tasks build on the model, the projection and the data layers; nothing below them imports them.
"""

from .generation import INITS, Generated, generate
from .ik import IKResult, solve_ik

__all__ = ["INITS", "Generated", "generate", "IKResult", "solve_ik"]
