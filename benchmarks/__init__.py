"""Timing tools of pe_jax: throughput benchmarks, profiles and the plain-Python baselines.

``python -m benchmarks.bench`` (``make bench``) runs every part and writes one JSON file and
one Markdown table; each part is also a program of its own (``python -m benchmarks.bench_<part>``).
"""
