"""Benchmarks (sff bench), not tests: speed against the messaging floor and at scale, trust under
stress (--trust), memory over a long run (--soak)."""
