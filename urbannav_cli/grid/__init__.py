"""Stage ``convert``: Nek5000 spectral-element output → regular structured grid (HDF5 + XDMF)."""
