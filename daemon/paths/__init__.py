"""Reference paths: the path in memory (and prepared for the tracker), its file, the store."""
