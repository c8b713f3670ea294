"""lqtjax: linear quadratic optimal tracking for manipulator trajectory generation."""

from lqtjax import systems
from lqtjax.systems import LinearSystem

__all__ = ["LinearSystem", "systems"]
