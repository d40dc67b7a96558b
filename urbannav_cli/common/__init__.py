"""Shared infrastructure: config profiles, errors, atomic outputs, progress bars, manifests."""
