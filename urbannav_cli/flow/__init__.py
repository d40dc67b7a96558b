"""FlowField: u(x, y, z, t) by tricubic Catmull-Rom in space and cubic Catmull-Rom in time."""

from .field import FlowField

__all__ = ["FlowField"]
