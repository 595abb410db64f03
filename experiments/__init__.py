"""Reproductions of the dissertation's studies (``tawe experiment NAME``; the names in
``experiments.registry``)."""
