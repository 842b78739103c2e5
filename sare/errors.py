"""User-facing errors: one line, naming what is wrong and how to fix it.

The CLI prints ``str(error)`` of any :class:`SareError` on stderr and exits with code 2.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class SareError(Exception):
    """An error caused by user input (a file, a recipe key, a component name)."""


class UnknownComponentError(SareError, LookupError):
    """A recipe names a component that no plugin registered."""

    def __init__(self, kind: str, name: str, available: Iterable[str], key: str | None = None):
        self.kind, self.name, self.available = kind, name, sorted(available)
        where = f" at '{key}'" if key else ""
        close = difflib.get_close_matches(name, self.available, n=1, cutoff=0.5)
        hint = f" Did you mean '{close[0]}'?" if close else ""
        listing = ", ".join(self.available) or "none"
        super().__init__(
            f"unknown {kind} '{name}'{where}.{hint} Available {_plural(kind)}: {listing} (see `sare plugins`)."
        )


def _plural(kind: str) -> str:
    return kind[:-1] + "ies" if kind.endswith("y") else kind + "s"


class DuplicateComponentError(SareError):
    """Two plugins registered the same (kind, name)."""


class ConfigError(SareError):
    """A recipe is malformed: unknown key, wrong type, missing file."""


def close_match(word: str, candidates: Iterable[str]) -> str:
    """Return ``" Did you mean 'x'?"`` for the closest candidate, or an empty string."""
    found = difflib.get_close_matches(word, list(candidates), n=1, cutoff=0.5)
    return f" Did you mean '{found[0]}'?" if found else ""
