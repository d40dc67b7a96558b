"""Overlapping block decomposition of the structured grid (``decompose``) and its index (``index``)."""
