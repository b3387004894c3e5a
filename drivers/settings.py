"""Typed settings: the pydantic base every configuration model derives from.

One place for what every settings table of a TOML file shares (the mission file, the
``[drivers.ROLE]`` tables, ``[navigator]``, ``[schedule]``; see :mod:`mission.config`):

* :class:`Settings`: unknown keys are refused (``extra="forbid"``), types are strict (a
  bool is not a number, ``9600.0`` is not an integer, ``"1.5"`` is not a number; an
  integer is taken for a float), NaN and infinities are refused, and a key a model
  retired (:attr:`Settings.retired`) is refused with its hint;
* :class:`Expect`: ``Annotated`` metadata saying what a valid value looks like ("a
  positive number") and, optionally, testing it;
* :func:`refuse`: the error a model validator raises for a cross-key check;
* :func:`parse`: validates a table and turns the first problem into one line in the
  project's format, ``FILE: KEY = VALUE: REASON`` (:func:`problem` finds it), with a
  "did you mean" for an unknown key.

This module sits in :mod:`drivers` so that drivers and mission can both use it (the
layers above import the ones below, never the other way).
"""

from __future__ import annotations

import difflib
import math
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Annotated, Any, ClassVar, TypeVar, Union

from pydantic import BaseModel, ConfigDict, GetCoreSchemaHandler, ValidationError, ValidationInfo, model_validator
from pydantic.fields import FieldInfo
from pydantic_core import PydanticCustomError, core_schema

_UNSET: Any = object()
#: The error type of :func:`refuse` (a cross-key check) and of :class:`Expect` tests.
REFUSED = "refused"
CHECK = "check"
_TABLE_ERRORS = frozenset({"model_type", "model_attributes_type", "dict_type"})


@dataclass(frozen=True)
class Expect:
    """``Annotated`` metadata: what a valid value is, in words ("a positive number"), and
    optionally a test the (converted) value must pass. The message of a bad value is
    ``must be WHAT``; the last :class:`Expect` of a field with a ``what`` names it."""

    what: str
    test: Callable[[Any], bool] | None = None

    def __get_pydantic_core_schema__(self, source: Any, handler: GetCoreSchemaHandler) -> core_schema.CoreSchema:
        schema = handler(source)
        if self.test is None:
            return schema
        return core_schema.with_info_after_validator_function(self._check, schema)

    def _check(self, value: Any, info: ValidationInfo) -> Any:
        if self.test is None or value is None or self.test(value):
            return value
        raise PydanticCustomError(
            CHECK, "{name} must be {what}, got {got}",
            {"name": info.field_name or "value", "what": self.what, "got": repr(value), "value": value},
        )


def positive(v: float) -> bool:
    return v > 0


def non_negative(v: float) -> bool:
    return v >= 0


def fraction(v: float) -> bool:
    return 0.0 <= v <= 1.0


def finite(v: float) -> bool:
    return math.isfinite(v)


PositiveFloat = Annotated[float, Expect("a positive number", positive)]
NonNegativeFloat = Annotated[float, Expect("a non-negative number", non_negative)]
Fraction = Annotated[float, Expect("a number within [0, 1]", fraction)]
PositiveInt = Annotated[int, Expect("a positive integer", positive)]
NonNegativeInt = Annotated[int, Expect("a non-negative integer", non_negative)]
Bool = Annotated[bool, Expect("true or false")]
NonEmptyStr = Annotated[str, Expect("a non-empty string", lambda v: bool(v.strip()))]


def refuse(key: str, reason: str, value: Any = _UNSET) -> PydanticCustomError:
    """The error a model validator raises: ``key`` (dotted, relative to the model; ``""``
    for the field being validated) is refused for ``reason``; ``value`` if it applies."""
    ctx: dict[str, Any] = {"key": key, "reason": reason}
    if value is not _UNSET:
        ctx["value"] = value
    return PydanticCustomError(REFUSED, "{key}: {reason}", ctx)


class Settings(BaseModel):
    """A settings table: strict, closed, finite. See the module docstring."""

    model_config = ConfigDict(
        extra="forbid", strict=True, allow_inf_nan=False, validate_default=False
    )

    #: Keys this table no longer has: ``{key: hint}`` (why, and what to use instead).
    retired: ClassVar[Mapping[str, str]] = {}

    @model_validator(mode="before")
    @classmethod
    def _refuse_retired(cls, data: Any) -> Any:
        if isinstance(data, Mapping):
            for key, hint in cls.retired.items():
                if key in data:
                    raise refuse(key, hint, data[key])
        return data


M = TypeVar("M", bound=BaseModel)


# ----------------------------------------------------------------- error translation
@dataclass(frozen=True)
class Words:
    """How a consumer names its problems (the mission file and the drivers differ)."""

    unknown: str = "unknown key"
    missing: str = "missing required key"
    #: Top-level keys are ``[sections]``: ``[lamps]: unknown section``.
    sections: bool = False
    #: A value of the wrong type is named by its plain type ("must be a number") and a
    #: non-finite number fails the expectation ("must be a positive number").
    plain_types: bool = False


@dataclass(frozen=True)
class Problem:
    """The first problem of a :class:`ValidationError`, ready for a one-line error."""

    key: str
    reason: str
    value: Any = _UNSET

    @property
    def has_value(self) -> bool:
        return self.value is not _UNSET


def _model_of(annotation: Any) -> type[BaseModel] | None:
    """The model class of a field's annotation (also ``Model | None``), else ``None``."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    if typing.get_origin(annotation) in (Union, types.UnionType):
        for arg in typing.get_args(annotation):
            if isinstance(arg, type) and issubclass(arg, BaseModel):
                return arg
    return None


def _is_mapping(annotation: Any) -> bool:
    origin = typing.get_origin(annotation)
    return origin is not None and isinstance(origin, type) and issubclass(origin, Mapping)


def _item_model(annotation: Any) -> type[BaseModel] | None:
    """The model of a list-of-models field's items (``list[Model]``), else ``None``."""
    if typing.get_origin(annotation) in (Union, types.UnionType):
        for arg in typing.get_args(annotation):
            found = _item_model(arg)
            if found is not None:
                return found
        return None
    if typing.get_origin(annotation) is list:
        (item,) = typing.get_args(annotation) or (None,)
        return _model_of(item)
    return None


def _value_model(annotation: Any) -> type[BaseModel] | None:
    """The model of a table-of-models field's values (``dict[str, Model]``), else ``None``."""
    if not _is_mapping(annotation):
        return None
    args = typing.get_args(annotation)
    return _model_of(args[1]) if len(args) == 2 else None


@dataclass
class _Walk:
    names: list[str]
    owner: type[BaseModel]
    info: FieldInfo | None = None
    truncated: bool = False
    #: The last name is a key of a table-valued field (``drivers.lamp``).
    in_table: bool = False
    #: The keys and list indices followed, to find the value in the raw table.
    path: list[int | str] = field(default_factory=list)
    #: The last part is an index into a list of tables (``events[2]``).
    indexed: bool = False


def _walk(model: type[BaseModel], loc: tuple[int | str, ...]) -> _Walk:
    """Follow ``loc`` through the models: the keys that name settings, an index into a
    list of tables as ``[i]`` (``events[2].at_s``); other list indices and union tags
    are cut off: the message names the whole value."""
    walk = _Walk([], model)
    current: type[BaseModel] | None = model
    for i, part in enumerate(loc):
        if walk.info is not None and current is None and _is_mapping(walk.info.annotation) and not walk.in_table:
            walk.names.append(str(part))
            walk.path.append(part)
            walk.in_table = True
            # a table of tables of settings (``[robots.NAME]``): on into the entry's model
            value_model = _value_model(walk.info.annotation)
            if value_model is not None and i + 1 < len(loc) and loc[i + 1] != "[key]":
                current = value_model
                walk.in_table = False
                walk.indexed = True  # the entry itself must be a table
            continue
        if isinstance(part, int) and current is None and walk.names and walk.info is not None:
            item = _item_model(walk.info.annotation)
            if item is not None:
                walk.names[-1] += f"[{part}]"
                walk.path.append(part)
                walk.indexed = True
                current = item
                continue
        if current is None or not isinstance(part, str):
            walk.truncated = True
            break
        walk.owner = current
        walk.path.append(part)
        walk.indexed = False
        if part not in current.model_fields:  # an unknown key: the last part
            walk.names.append(part)
            walk.info = None
            walk.truncated = i < len(loc) - 1
            break
        walk.names.append(part)
        walk.info = current.model_fields[part]
        current = _model_of(walk.info.annotation)
    return walk


def _expectation(info: FieldInfo | None) -> str:
    if info is None:
        return "valid"
    for item in reversed([*_inner_metadata(info.annotation), *info.metadata]):
        if isinstance(item, Expect) and item.what:
            return item.what
    return _plain(info)


def _inner_metadata(annotation: Any) -> list[Any]:
    """The ``Annotated`` metadata inside ``X | None`` (pydantic keeps only the outer)."""
    found: list[Any] = []
    if typing.get_origin(annotation) in (Union, types.UnionType):
        for arg in typing.get_args(annotation):
            if typing.get_origin(arg) is Annotated:
                found.extend(arg.__metadata__)
    return found


def _plain(info: FieldInfo | None) -> str:
    if info is None:
        return "valid"
    if _is_mapping(info.annotation):
        return "a table"
    plain = {float: "a number", int: "an integer", bool: "true or false", str: "a string", list: "a list"}
    annotation = info.annotation
    if typing.get_origin(annotation) in (Union, types.UnionType):
        annotation = next((a for a in typing.get_args(annotation) if a is not type(None)), annotation)
    if typing.get_origin(annotation) is Annotated:
        annotation = typing.get_args(annotation)[0]
    origin = typing.get_origin(annotation) or annotation
    return plain.get(origin, "valid") if isinstance(origin, type) else "valid"


def _lookup(raw: Any, path: list[int | str]) -> Any:
    for part in path:
        if isinstance(part, int) and isinstance(raw, list) and 0 <= part < len(raw):
            raw = raw[part]
        elif isinstance(part, str) and isinstance(raw, Mapping) and part in raw:
            raw = raw[part]
        else:
            return _UNSET
    return raw


def _value(error: Any, raw: Mapping[str, Any], walk: _Walk) -> Any:
    """The value a message names: the converted one for a number (``-5.0``), as written
    for a list or table, the whole of it when the problem is inside it."""
    given = _lookup(raw, walk.path)
    ctx = error.get("ctx") or {}
    if "value" in ctx and not isinstance(given, (list, dict)):
        return ctx["value"]
    return given if walk.truncated or given is not _UNSET else error.get("input")


def did_you_mean(key: str, known: list[str], *, brackets: bool = False) -> str:
    """`` (did you mean X?)`` for a close match, else `` (expected one of ...)``."""
    fmt = "[{}]" if brackets else "{}"
    close = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
    if close:
        return f" (did you mean {fmt.format(close[0])}?)"
    return f" (expected one of {', '.join(fmt.format(k) for k in known)})"


def problem(err: ValidationError, model: type[BaseModel], raw: Mapping[str, Any], words: Words = Words()) -> Problem:
    """The first problem ``err`` found validating ``raw`` with ``model``, in words; an
    unknown key comes first (a typo explains the key it left missing)."""
    errors = err.errors(include_url=False)
    first = next((e for e in errors if e["type"] == "extra_forbidden"), errors[0])
    kind = first["type"]
    ctx = first.get("ctx") or {}
    walk = _walk(model, tuple(first["loc"]))
    key = ".".join(walk.names)
    top = words.sections and len(walk.names) == 1 and not walk.truncated
    value = _value(first, raw, walk)
    if kind == REFUSED:
        key = ".".join(p for p in (key, str(ctx["key"])) if p)
        return Problem(key, str(ctx["reason"]), ctx.get("value", _UNSET))
    if kind == "extra_forbidden" and not walk.truncated:
        known = list(walk.owner.model_fields)
        unknown = "unknown section" if top else words.unknown
        field = f"[{key}]" if top else key
        reason = unknown + did_you_mean(walk.names[-1], known, brackets=top)
        return Problem(field, reason) if top else Problem(field, reason, first.get("input"))
    if kind == "missing" and not walk.truncated:
        return Problem(f"[{key}]", "missing required section") if top else Problem(key, words.missing)
    tabled = walk.in_table or walk.indexed or _model_of(walk.info.annotation if walk.info else None)
    if kind in _TABLE_ERRORS and tabled:
        return Problem(key, "must be a table", value)
    if kind == "finite_number" and not walk.truncated and not words.plain_types:
        return Problem(key, "must be a finite number", value)
    if words.plain_types and kind.endswith("_type") and not walk.truncated:
        return Problem(key, f"must be {_plain(walk.info)}", value)
    return Problem(key, f"must be {_expectation(walk.info)}", value)


def parse(
    model: type[M],
    raw: Mapping[str, Any],
    *,
    error: Callable[..., Exception],
    file: Any = None,
    prefix: str = "",
    words: Words = Words(),
    context: Mapping[str, Any] | None = None,
) -> M:
    """``raw`` validated by ``model``; the first problem raised as
    ``error(reason, file=file, field=prefix.KEY[, value=VALUE])`` (one line)."""
    try:
        return model.model_validate(raw, context=dict(context or {}))
    except ValidationError as err:
        found = problem(err, model, raw, words)
        field = ".".join(p for p in (prefix, found.key) if p)
        if found.has_value:
            raise error(found.reason, file=file, field=field, value=found.value) from None
        raise error(found.reason, file=file, field=field) from None


# ------------------------------------------------------------------ documentation
def computed_default(words: str) -> dict[str, Any]:
    """A field's ``json_schema_extra`` for a default computed elsewhere (another section,
    the environment), in ``words`` for the README (see :func:`default_text`)."""
    return {"default_text": words}


def default_text(info: FieldInfo) -> str:
    """A field's default as the README shows it (``required`` when there is none)."""
    if info.is_required():
        return "required"
    extra = info.json_schema_extra
    if isinstance(extra, dict) and "default_text" in extra:
        return str(extra["default_text"])
    if info.default_factory is not None:
        return ""
    value = info.default
    if value is None:
        return "unset"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    return repr(value)


def setting_rows(model: type[BaseModel], prefix: str) -> list[tuple[str, str, str]]:
    """``(dotted key, default, description)`` of every setting of ``model`` (its own
    fields; nested models and tables are left to their own tables)."""
    rows: list[tuple[str, str, str]] = []
    for name, info in model.model_fields.items():
        if _model_of(info.annotation) is not None:
            continue
        rows.append((f"{prefix}.{name}" if prefix else name, default_text(info), info.description or ""))
    return rows
