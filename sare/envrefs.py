"""Recipes may not read environment variables unless the user allows it.

OmegaConf resolves ``${oc.env:VAR}`` anywhere in a recipe, and the resolved recipe is saved in
``resolved.yaml``, checkpoint metadata and results tables: an untrusted recipe could copy a
secret (a token in the environment) into a shared run folder. Such a reference is refused with
one line naming the key, unless the environment sets :data:`ALLOW_VAR` to ``1``.
"""

from __future__ import annotations

import os
import re
from typing import Any

from omegaconf import DictConfig, OmegaConf

from sare.errors import ConfigError

#: set to 1 to let recipes read environment variables (their values are then saved with the run)
ALLOW_VAR = "SARE_ALLOW_ENV"
_ENV_REF = re.compile(r"\$\{[^}]*oc\.env\s*:")


def env_references(value: Any, key: str = "") -> list[str]:
    """Dotted keys whose (unresolved) value reads an environment variable."""
    if isinstance(value, dict):
        return [k for name, item in value.items() for k in env_references(item, f"{key}.{name}" if key else str(name))]
    if isinstance(value, list):
        return [k for i, item in enumerate(value) for k in env_references(item, f"{key}.{i}")]
    return [key] if isinstance(value, str) and _ENV_REF.search(value) else []


def refuse_env(node: DictConfig, origin: str) -> None:
    """A :class:`ConfigError` if ``node`` reads an environment variable and that is not allowed."""
    if os.environ.get(ALLOW_VAR) == "1":
        return
    found = env_references(OmegaConf.to_container(node, resolve=False))
    if found:
        raise ConfigError(f"{origin}: '{found[0]}' reads an environment variable (oc.env), whose value would be saved in resolved.yaml "
                          f"and the checkpoint; write the value itself, or set {ALLOW_VAR}=1 to allow it")
