"""Write a validated configuration back to TOML (TOML has no null: unset optional values are left out)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import tomli_w
from pydantic import BaseModel


def _drop_none(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _drop_none(v) for k, v in x.items() if v is not None}
    if isinstance(x, list | tuple):
        return [_drop_none(v) for v in x]
    return x


def write_config(cfg: BaseModel, path: Path, exclude_unset: bool = False) -> Path:
    """`exclude_unset`: leave out what the configuration took by default (e.g. a scenario's `bus`)."""
    path.write_text(tomli_w.dumps(_drop_none(cfg.model_dump(mode="json", exclude_unset=exclude_unset))))
    return path
