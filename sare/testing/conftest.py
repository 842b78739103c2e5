"""The fixtures of :mod:`sare.testing`'s suite (pytest loads this file beside the tests, from an
installed sare too)."""

from sare.testing.fixtures import batch, batch_and_samples, objects, seeded  # noqa: F401
