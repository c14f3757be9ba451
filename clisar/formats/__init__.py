"""Run outputs in exchange formats (optional extras)."""
