"""Thin experiment scripts over lqtjax (importable from the repository root)."""
