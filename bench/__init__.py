"""Benchmarks that print ratios against a baseline measured side by side in the same call."""
