"""The shipped example scenarios (``tawe_lab/examples/*.toml``, package data; the repository's
``examples/`` is a link to them), read through :mod:`importlib.resources` so that an installed
wheel serves them as well as a checkout."""

from __future__ import annotations

import tomllib
from importlib.resources import files
from importlib.resources.abc import Traversable
from typing import Any

__all__ = ["example_names", "example_text", "load_example"]


def _folder() -> Traversable:
    return files("tawe_lab").joinpath("examples")


def example_names() -> list[str]:
    """File names of the examples (``active_fixed.toml`` ...), sorted."""
    return sorted(p.name for p in _folder().iterdir() if p.name.endswith(".toml"))


def example_text(name: str) -> str:
    """The TOML text of example ``name`` (with or without ``.toml``); KeyError names the choices."""
    fname = name if name.endswith(".toml") else f"{name}.toml"
    if fname not in example_names():
        raise KeyError(f"no example scenario {name!r}; there are {', '.join(example_names())}")
    return _folder().joinpath(fname).read_text(encoding="utf-8")


def load_example(name: str) -> dict[str, Any]:
    """Example ``name`` parsed (a fresh dict on every call: callers may change it)."""
    return tomllib.loads(example_text(name))
