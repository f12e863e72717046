"""The error of a run configuration value, and the unknown-key check that raises it.

Its own module so that the configuration's parts (:mod:`.iteration`, :mod:`.stability`)
and the run configuration that composes them (:mod:`.config`) import it without an
import circle.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields
from typing import Any

from railcosim.protocol.errors import SetupError

__all__ = ["ConfigError", "known_keys_only"]


class ConfigError(SetupError):
    """A run configuration value is missing, unknown or out of range (names the key)."""


def known_keys_only(d: Any, cls: type, prefix: str) -> None:
    """ConfigError naming ``prefix.key`` unless ``d`` is a map whose keys are fields of ``cls``."""
    if not isinstance(d, Mapping):
        raise ConfigError(f"{prefix}: must be a map, got {type(d).__name__}")
    known = {f.name for f in fields(cls)}
    for key in d:
        if key not in known:
            raise ConfigError(f"{prefix}.{key}: unknown key; known keys: {sorted(known)}")
