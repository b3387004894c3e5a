"""The planning layer's exceptions.

Every error raised by :mod:`planning` derives from :class:`PlanningError`. Errors
caused by bad input derive from :class:`InputError` and render as one line naming the
file, the field and the offending value; the command line turns them into that line
and an exit code (see the README), never a traceback.
"""

from __future__ import annotations

from pathlib import Path, PurePath
from typing import Any

_UNSET: Any = object()


class PlanningError(Exception):
    """Base of every error raised by the planning layer."""


class InputError(PlanningError):
    """Bad input: a file, a field of it, or a value in it is not acceptable.

    ``str(err)`` is one line: ``FILE: FIELD = VALUE: REASON`` (parts that do not
    apply are left out).
    """

    def __init__(
        self,
        reason: str,
        *,
        file: str | Path | None = None,
        field: str | None = None,
        value: Any = _UNSET,
    ) -> None:
        self.reason = reason
        self.file = None if file is None else str(file)
        self.field = field
        self.value = None if value is _UNSET else value
        self.has_value = value is not _UNSET
        super().__init__(self._render())

    def _render(self) -> str:
        head: list[str] = []
        if self.file is not None:
            head.append(self.file)
        if self.field is not None:
            field = self.field
            if self.has_value:
                field += f" = {_short_repr(self.value)}"
            head.append(field)
        elif self.has_value:
            head.append(_short_repr(self.value))
        text = ": ".join(head + [self.reason])
        return " ".join(text.split())  # always one line


class MapError(InputError):
    """A map YAML or its image is missing, unreadable, truncated or invalid."""


class RoomError(InputError):
    """A room polygon (GeoJSON) or a zone polygon is missing or invalid."""


class ZoneError(InputError):
    """The requested part of the map cannot be selected (seed, zone, no free cell)."""


class GeometryError(PlanningError):
    """A geometric operation produced no usable result (e.g. nothing reachable)."""


#: An error line shows a value's repr up to this many characters (a text, such as a
#: path, up to TEXT_LIMIT), longer ones cut in the middle: a path keeps its file name.
VALUE_LIMIT = 80
TEXT_LIMIT = 240


def _short_repr(value: Any) -> str:
    text = repr(value)
    limit = TEXT_LIMIT if isinstance(value, (str, PurePath)) else VALUE_LIMIT
    if len(text) > limit:
        keep = limit - 3
        text = text[: keep // 2] + "..." + text[len(text) - (keep - keep // 2) :]
    return text
