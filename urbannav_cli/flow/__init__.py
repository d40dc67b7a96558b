"""FlowField: u(x, y, z, t) by tricubic Catmull-Rom in space and cubic Catmull-Rom in time."""

from ..common.runtime import prefer_threading_layer

# Before any flow or block kernel can run: numba fixes its threading layer at the first parallel launch,
# and opening a dataset flow launches first (common/runtime.py). Every env, make_flow and the CLI import this.
prefer_threading_layer()

from .field import FlowField  # noqa: E402

__all__ = ["FlowField"]
