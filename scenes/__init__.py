"""scenes: the world and its ground truth (slope, targets, cameras, lens models, stations, control cases)."""
