"""The base of every spec block, and the number types the blocks share."""

from __future__ import annotations

from typing import Annotated, Any, ClassVar

from pydantic import BaseModel, ConfigDict, Field, model_serializer


def omit_later_keys(block: BaseModel, data: Any) -> Any:
    """``data`` (a block's dump) without the keys of its ``_LATER_KEYS`` that hold their
    default (see :class:`Block`)."""
    later = {k for c in type(block).__mro__ for k in getattr(c, "_LATER_KEYS", ())}
    if later and isinstance(data, dict):
        fields = type(block).model_fields
        for key in sorted(later):
            if getattr(block, key) != fields[key].get_default(call_default_factory=True):
                continue
            for name in (key, fields[key].alias):  # dumped by name or by alias
                if name is not None:
                    data.pop(name, None)
    return data


class Block(BaseModel):
    """Base of every spec block: unknown keys and non-finite numbers are rejected.

    Keys added after a schema version shipped are listed in ``_LATER_KEYS``: they stay out
    of the dump while they hold their default, so the config hashes (run identities) of
    existing specs do not change.
    """

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, populate_by_name=True)
    _LATER_KEYS: ClassVar[tuple[str, ...]] = ()

    @model_serializer(mode="wrap")
    def _omit_later_keys_at_default(self, handler: Any) -> Any:
        return omit_later_keys(self, handler(self))


PosFloat = Annotated[float, Field(gt=0)]
NonNegFloat = Annotated[float, Field(ge=0)]
#: a seed numpy's generators and HDF5's int64 attributes both take
Seed = Annotated[int, Field(ge=0, le=2**63 - 1)]
Pair = tuple[float, float]
