"""Shared test configuration: property tests are derandomized so the suite is deterministic."""

from __future__ import annotations

from hypothesis import settings

settings.register_profile("tawe", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("tawe")
