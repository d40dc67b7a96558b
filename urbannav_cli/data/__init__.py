"""``urbannav data verify / lineage / status``: checks over the manifest records (DESIGN §5)."""
