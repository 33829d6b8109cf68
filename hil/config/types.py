"""Constrained scalar and vector types shared by the configuration schemas (units in the field comments)."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

Pos = Annotated[float, Field(gt=0.0)]
NonNeg = Annotated[float, Field(ge=0.0)]
Fraction = Annotated[float, Field(ge=0.0, le=1.0)]
Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
Vec3Pos = tuple[Pos, Pos, Pos]
Vec3NonNeg = tuple[NonNeg, NonNeg, NonNeg]
Seconds = Annotated[float, Field(gt=0.0, le=3600.0)]
RateHz = Annotated[float, Field(gt=0.0, le=10000.0)]
