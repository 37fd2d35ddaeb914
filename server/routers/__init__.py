"""One thin router per resource: runs, recordings, presets (and health/schema)."""
