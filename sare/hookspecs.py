"""Plugin hooks. Plugin modules import only ``hookimpl`` from here, so they stay cheap to import."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pluggy

hookspec = pluggy.HookspecMarker("sare")
hookimpl = pluggy.HookimplMarker("sare")

#: ``register(kind, name, target, description="")``; ``target`` is ``"module:attr"`` or a callable.
Register = Callable[..., None]


@hookspec
def register_components(register: Register) -> None:
    """Register components: ``register("encoder", "shapevae", "sare_shapevae.encoder:ShapeVAEEncoder")``."""


@hookspec
def register_commands(subparsers: Any) -> None:
    """Add ``sare`` sub-commands to the argparse sub-parser collection."""
