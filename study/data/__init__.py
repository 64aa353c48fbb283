"""The seed paper's tables (package data; see SOURCE.md)."""
