"""The performance figures of the README's "Performance" section; run them all with ``python -m
benchmarks``."""
