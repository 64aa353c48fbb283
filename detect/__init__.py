"""detect: images -> image observations of coded targets (issue 4)."""
