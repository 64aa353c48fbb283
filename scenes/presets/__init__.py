"""Presets shipped as package data: paper.toml, quick.toml."""
