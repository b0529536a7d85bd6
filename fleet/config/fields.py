"""The field types and the strict base every config table is made of."""

from __future__ import annotations

from typing import Annotated

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from fleet.core.names import NAME_PATTERN, RESERVED_NAMES

# strict: a number in quotes ("0.3") is a mistake to name, not a number; an integer is a number of its own kind
Finite = Annotated[float, Field(allow_inf_nan=False, strict=True)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False, strict=True)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False, strict=True)]
Fraction = Annotated[float, Field(ge=0, le=1, strict=True)]
Flag = Annotated[bool, Field(strict=True)]
Integer = Annotated[int, Field(strict=True)]
Name = Annotated[str, Field(pattern=NAME_PATTERN, max_length=64)]
Vec2 = tuple[Finite, Finite]


def _not_reserved(name: str) -> str:
    if name in RESERVED_NAMES:
        raise ValueError(f"'{name}' is reserved for the {name} process")
    return name


VertexName = Annotated[Name, AfterValidator(_not_reserved)]  # a vehicle's or the reference's name


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
