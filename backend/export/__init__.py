"""Session downloads: BVH, CSV, JSON metadata, and a zip of everything (``docs/api.md``)."""
