"""Experiments: each script answers one question (README.md here maps them to RESULTS.md)."""
