"""adjust: self-calibrating bundle adjustment (issue 5)."""
