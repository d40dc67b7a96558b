"""Nek5000 ``#std`` field files: reader, writer, series files and GLL points.

Public API: :func:`write_std`, :func:`write_series`, :func:`gll_points` (``writer``),
:func:`read_std`, :func:`read_header`, :func:`read_series` (``reader``).
"""

from .format import gll_points
from .reader import NekField, NekHeader, NekSeries, read_header, read_series, read_std
from .writer import write_series, write_std

__all__ = ["gll_points", "write_std", "write_series", "read_std", "read_header", "read_series",
           "NekField", "NekHeader", "NekSeries"]
