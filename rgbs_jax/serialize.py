"""The JSON form of config values: one conversion for every config that is saved as JSON
(`TrainConfig.to_dict`, head configs, the exporter's manifest). Imports nothing of the package."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def jsonable(x: Any) -> Any:
    """`x` with every mapping as a dict and every tuple or list as a list, recursively; other
    values unchanged (dataclass fields are ints, floats, strings, None and nestings of them)."""
    if isinstance(x, Mapping):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    return x
