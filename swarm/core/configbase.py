"""The base of every config model (pure): frozen, strict, and "none" for None."""

from __future__ import annotations

import typing

from pydantic import BaseModel, ConfigDict, ValidationInfo, field_validator

#: How a TOML file says "no value" (TOML has no null) for a field that allows None.
NONE_WORD = "none"


def _admits_none(annotation: object) -> bool:
    return annotation is None or type(None) in typing.get_args(annotation)


class FrozenConfig(BaseModel):
    """Base of every config model: frozen, unknown fields and NaN / inf refused, and the
    word "none" read as None where a field allows None (TOML and the command line
    have no null)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _none_word(cls, value: object, info: ValidationInfo) -> object:
        # `max_speed = "none"` in a scenario file is None (paper-exact: no bound).
        if isinstance(value, str) and value.strip().lower() == NONE_WORD and info.field_name:
            if _admits_none(cls.model_fields[info.field_name].annotation):
                return None
        return value


__all__ = ["NONE_WORD", "FrozenConfig"]
