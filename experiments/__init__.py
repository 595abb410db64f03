"""Reproductions of the dissertation's studies (``tawe experiment NAME``) and benchmarks."""
