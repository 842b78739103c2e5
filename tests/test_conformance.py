"""The registry-driven conformance suite: it lives in :mod:`sare.testing` (installed with sare, so
a plugin's own CI runs it with ``pytest --pyargs sare.testing``) and is collected here too."""

from sare.testing.test_conformance import *  # noqa: F403
