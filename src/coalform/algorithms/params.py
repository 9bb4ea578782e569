"""Declarative algorithm parameters: each field of a parameters dataclass states its type, its
bounds or choices and its documentation, and this module checks, parses and describes them.

A parameters class is a frozen dataclass deriving from :class:`Params`; every field has a
default and is declared with :func:`param` (or ``field(metadata=...)`` with the same keys)::

    @dataclass(frozen=True)
    class MyParams(Params):
        order: Literal["value", "index"] = param("value", doc="how robots rank tasks")
        max_rounds: int = param(10_000, ge=2, doc="engine-round cap")

The type hint gives the type (``int``, ``float``, ``bool``, ``str``, ``Literal[...]`` for a
choice, ``X | None``) and the metadata the rest: ``ge``, ``gt``, ``le``, ``lt`` (numeric bounds),
``choices`` (allowed values of a non-``Literal`` field) and ``doc`` (one line for
``coalform algorithms``, the documentation site and ``--help``). A value is checked when the
parameters are built, from Python, the command line (``--param key=value``) or a grid file
alike, and refused with one :class:`~coalform.errors.InvalidParameterError` that names the
parameter, the value and what it must be.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

from coalform.errors import InvalidParameterError

__all__ = [
    "BOUND_KEYS",
    "Params",
    "check_params",
    "describe_params",
    "param",
    "parse_options",
    "parse_param_pairs",
    "parse_param_value",
]

T = TypeVar("T")

BOUND_KEYS: tuple[str, ...] = ("ge", "gt", "le", "lt")
"""The numeric bounds a field's metadata may give: ``>=``, ``>``, ``<=``, ``<``."""
_SYMBOL = {"ge": ">=", "gt": ">", "le": "<=", "lt": "<"}
_INT64 = 2**63


@dataclass(frozen=True)
class Params:
    """Base of an algorithm's parameters: a frozen dataclass whose fields declare their bounds.

    Building an instance checks every field against its type hint and metadata
    (:func:`check_params`). A subclass with a rule that spans fields adds a ``__post_init__``
    that calls ``super().__post_init__()`` first and raises
    :class:`~coalform.errors.InvalidParameterError`.

    Examples
    --------
    >>> import typing
    >>> @dataclass(frozen=True)
    ... class Demo(Params):
    ...     order: typing.Literal["value", "index"] = param("value", doc="how robots rank tasks")
    ...     max_rounds: int = param(10, ge=2, doc="engine-round cap")
    >>> Demo(max_rounds=3).max_rounds
    3
    >>> Demo(max_rounds=1)
    Traceback (most recent call last):
    ...
    coalform.errors.InvalidParameterError: Demo: parameter max_rounds: must be >= 2, got 1
    """

    suggest: ClassVar[Mapping[str, str]] = {}
    """Names that are not parameters but that a user may reach for, mapped to the parameter
    they mean; the error for such an unknown name suggests it (as it suggests close
    spellings)."""

    def __post_init__(self) -> None:
        check_params(self)


def param(
    default: T,
    *,
    doc: str,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    choices: Sequence[Any] | None = None,
) -> T:
    """A parameter field: its default, its documentation and its bounds or choices.

    The same as ``dataclasses.field(default=default, metadata={"doc": doc, "ge": ge, ...})``
    with the unset bounds left out; ``choices`` is for a field whose type is not a
    ``Literal`` (a ``Literal`` hint gives its choices itself).

    Examples
    --------
    >>> param(3, ge=1, doc="polls per member").metadata["ge"]
    1
    """
    meta: dict[str, Any] = {"doc": doc}
    for key, bound in zip(BOUND_KEYS, (ge, gt, le, lt), strict=True):
        if bound is not None:
            meta[key] = bound
    if choices is not None:
        meta["choices"] = tuple(choices)
    field: T = dataclasses.field(default=default, metadata=meta)
    return field


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    """The resolved type hints of a parameters class (resolved once per class)."""
    hints = _HINTS.get(cls)
    if hints is None:
        hints = _HINTS[cls] = typing.get_type_hints(cls)
    return hints


def _fields(cls: type) -> tuple[dataclasses.Field[Any], ...]:
    return tuple(f for f in dataclasses.fields(cls) if f.init)


def _num(x: float) -> str:
    """A bound as people write it: ``2**53`` for a large power of two, else the number."""
    if isinstance(x, int) and x >= 2**20 and x & (x - 1) == 0:
        return f"2**{x.bit_length() - 1}"
    return f"{x:g}" if isinstance(x, float) else str(x)


def bounds_text(meta: Mapping[str, Any]) -> str:
    """What a field's metadata allows, in words: ``>= 1``, ``in [0, 1)``, ``one of a, b``.

    Examples
    --------
    >>> bounds_text({"ge": 0, "lt": 1}), bounds_text({"gt": 0}), bounds_text({})
    ('in [0, 1)', '> 0', '')
    """
    lo = next((k for k in ("ge", "gt") if meta.get(k) is not None), None)
    hi = next((k for k in ("le", "lt") if meta.get(k) is not None), None)
    parts = []
    if lo and hi:
        left = "[" if lo == "ge" else "("
        right = "]" if hi == "le" else ")"
        parts.append(f"in {left}{_num(meta[lo])}, {_num(meta[hi])}{right}")
    elif lo or hi:
        key = lo or hi
        assert key is not None
        parts.append(f"{_SYMBOL[key]} {_num(meta[key])}")
    if meta.get("choices") is not None:
        parts.append("one of " + ", ".join(map(str, meta["choices"])))
    return ", ".join(parts)


def _same(value: Any, choice: Any) -> bool:
    return bool(value == choice) and type(value) is type(choice)  # True is not 1


def _type_reason(value: Any, hint: Any) -> str | None:
    """Why ``value`` is not of type ``hint`` (None: it is, or the type is not one we check)."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None:
            return None if type(None) in args else f"must not be none, got {value!r}"
        reasons = [_type_reason(value, a) for a in args if a is not type(None)]
        return None if None in reasons else reasons[0]
    if origin is typing.Literal:
        allowed = typing.get_args(hint)
        if any(_same(value, a) for a in allowed):
            return None
        return f"must be one of {', '.join(map(str, allowed))}, got {value!r}"
    if hint is bool:
        return None if isinstance(value, bool) else f"must be true or false, got {value!r}"
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            return f"must be an integer, got {value!r}"
        return (
            None
            if -_INT64 < value < _INT64
            else f"must be an integer with |x| < 2**63, got {value}"
        )
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            return f"must be a number, got {value!r}"
        try:
            finite = math.isfinite(value)
        except OverflowError:  # an int beyond any float
            finite = False
        return None if finite else f"must be a finite number, got {value!r}"
    if hint is str:
        return None if isinstance(value, str) else f"must be a string, got {value!r}"
    return None


def _bound_reason(value: Any, meta: Mapping[str, Any]) -> str | None:
    """Why ``value`` (of the right type) is outside the field's bounds or choices."""
    if value is None:
        return None
    choices = meta.get("choices")
    if choices is not None and not any(_same(value, c) for c in choices):
        return f"must be {bounds_text({'choices': choices})}, got {value!r}"
    ok = all(
        meta.get(key) is None or test(value, meta[key])
        for key, test in (
            ("ge", lambda v, b: v >= b),
            ("gt", lambda v, b: v > b),
            ("le", lambda v, b: v <= b),
            ("lt", lambda v, b: v < b),
        )
    )
    if ok:
        return None
    return f"must be {bounds_text({k: meta.get(k) for k in BOUND_KEYS})}, got {value!r}"


def _error(owner: str, name: str, value: Any, reason: str) -> InvalidParameterError:
    return InvalidParameterError(
        f"{owner}: parameter {name}: {reason}", owner=owner, param=name, value=value, reason=reason
    )


def _fast_type(hint: Any) -> Callable[[Any], bool] | None:
    """A quick test that accepts the common values of ``hint`` (exact built-in types); None
    when there is none. A value it does not accept goes through :func:`_type_reason`."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        arms = [a for a in typing.get_args(hint) if a is not type(None)]
        inner = _fast_type(arms[0]) if len(arms) == 1 else None
        if inner is None:
            return None
        return lambda v: v is None or inner(v)
    if origin is typing.Literal:
        allowed = typing.get_args(hint)
        if not all(type(a) is str for a in allowed):
            return None
        names = frozenset(allowed)
        return lambda v: type(v) is str and v in names
    if hint is int:
        return lambda v: type(v) is int and -_INT64 < v < _INT64
    if hint is float:
        return lambda v: (
            (type(v) is float and math.isfinite(v)) or (type(v) is int and -_INT64 < v < _INT64)
        )
    if hint in (bool, str):
        return lambda v: type(v) is hint
    return None


def _fast_bounds(meta: Mapping[str, Any]) -> Callable[[Any], bool]:
    """A quick test of the numeric bounds and choices (for a value of the right type)."""
    lo, lo_open = (meta["gt"], True) if meta.get("gt") is not None else (meta.get("ge"), False)
    hi, hi_open = (meta["lt"], True) if meta.get("lt") is not None else (meta.get("le"), False)
    choices = meta.get("choices")
    if choices is not None:
        return lambda v: v is None or any(_same(v, c) for c in choices)
    if lo is None and hi is None:
        return lambda v: True
    if meta.get("ge") is not None and meta.get("gt") is not None:  # both: the slow path
        return lambda v: False
    if meta.get("le") is not None and meta.get("lt") is not None:
        return lambda v: False

    def inside(v: Any) -> bool:
        if v is None:
            return True
        if lo is not None and not (v > lo if lo_open else v >= lo):
            return False
        return hi is None or (v < hi if hi_open else v <= hi)

    return inside


_Rule = tuple[str, Callable[[Any], bool], Any, Mapping[str, Any]]
_RULES: dict[type, tuple[_Rule, ...]] = {}


def _rules(cls: type) -> tuple[_Rule, ...]:
    """Per field of ``cls``: its name, a quick acceptance test, its hint and its metadata
    (built once per class: checking the parameters is on every algorithm's construction)."""
    rules = _RULES.get(cls)
    if rules is None:
        hints = _hints(cls)
        built = []
        for f in _fields(cls):
            fast_type = _fast_type(hints[f.name])
            fast_bounds = _fast_bounds(f.metadata)
            if fast_type is None:
                accept: Callable[[Any], bool] = lambda v: False  # noqa: E731
            else:
                accept = (lambda t, b: lambda v: t(v) and b(v))(fast_type, fast_bounds)
            built.append((f.name, accept, hints[f.name], f.metadata))
        rules = _RULES[cls] = tuple(built)
    return rules


def check_params(params: Any, *, owner: str | None = None) -> None:
    """Check every field of the dataclass instance ``params`` against its type and metadata.

    Raises
    ------
    InvalidParameterError
        For the first field out of type, bounds or choices, naming ``owner`` (default: the
        class's name), the field, the value and what it must be.
    """
    cls = type(params)
    for name, accept, hint, meta in _rules(cls):
        value = getattr(params, name)
        if accept(value):
            continue
        reason = _type_reason(value, hint) or _bound_reason(value, meta)
        if reason is not None:
            raise _error(owner or cls.__qualname__, name, value, reason)


def _unknown(cls: type, key: str, owner: str) -> InvalidParameterError:
    names = [f.name for f in _fields(cls)]
    suggest: Mapping[str, str] = getattr(cls, "suggest", {})
    close = [suggest[key]] if key in suggest else difflib.get_close_matches(key, names, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    valid = ", ".join(sorted(names)) or "none"
    return InvalidParameterError(
        f"{owner}: unknown parameter {key!r}{hint}; valid parameters: {valid}",
        owner=owner,
        param=key,
        reason="unknown parameter",
    )


def parse_options(cls: type[T], options: Mapping[str, Any], *, owner: str) -> T:
    """An instance of the parameters dataclass ``cls`` from ``{name: value}``.

    Values may be strings, as on the command line (converted by :func:`parse_param_value`), or
    typed values, as from a grid file or Python. Every field is then checked
    (:func:`check_params`), also for a plain dataclass that does not derive from
    :class:`Params`.

    Raises
    ------
    InvalidParameterError
        For an unknown name (suggesting the closest one), a value that does not convert or is
        out of bounds, naming ``owner`` (the algorithm), the parameter and the value.
    """
    fields = {f.name for f in _fields(cls)}
    hints = _hints(cls)
    values: dict[str, Any] = {}
    for key, raw in options.items():
        if key not in fields:
            raise _unknown(cls, key, owner)
        try:
            values[key] = parse_param_value(raw, hints[key])
        except (TypeError, ValueError) as exc:
            raise _error(owner, key, raw, str(exc)) from exc
    try:
        made = cls(**values)
    except InvalidParameterError as exc:
        if exc.param is not None and exc.reason is not None:
            raise _error(owner, exc.param, exc.value, exc.reason) from exc
        raise InvalidParameterError(f"{owner}: {exc}", owner=owner) from exc
    except (TypeError, ValueError) as exc:  # a plugin's own __post_init__
        raise InvalidParameterError(f"{owner}: {exc}", owner=owner) from exc
    if not isinstance(made, Params):
        check_params(made, owner=owner)
    return made


def type_name(hint: Any) -> str:
    """``int``, ``float | None``, ``one of any|open``: a parameter's type for humans."""
    origin = typing.get_origin(hint)
    if origin is typing.Literal:
        return "one of " + "|".join(str(a) for a in typing.get_args(hint))
    if origin in (typing.Union, types.UnionType):
        return " | ".join(type_name(a) for a in typing.get_args(hint))
    if hint is type(None):
        return "None"
    return str(getattr(hint, "__name__", hint))


def describe_params(cls: type) -> dict[str, dict[str, Any]]:
    """``{name: {default, type, bounds, doc}}`` of every field, from its hint and metadata.

    ``bounds`` is :func:`bounds_text` of the metadata (``""`` when the type says it all).

    Examples
    --------
    >>> from coalform.algorithms.recovery import RecoveryParams
    >>> describe_params(RecoveryParams)["roll_call_tries"]["bounds"]
    '>= 1'
    """
    hints = _hints(cls)
    out = {}
    for f in _fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else None
        out[f.name] = {
            "default": default,
            "type": type_name(hints[f.name]),
            "bounds": bounds_text(f.metadata),
            "doc": f.metadata.get("doc", ""),
        }
    return out


def parse_param_pairs(pairs: Sequence[str]) -> dict[str, str]:
    """``["key=value", ...]`` (the CLI's repeated ``--param``) as ``{key: value}``, stripped.

    Examples
    --------
    >>> parse_param_pairs(["eps_inc = 2", "trace=true"])
    {'eps_inc': '2', 'trace': 'true'}
    >>> parse_param_pairs(["oops"])
    Traceback (most recent call last):
    ...
    coalform.errors.InvalidParameterError: --param 'oops': use KEY=VALUE
    >>> parse_param_pairs(["a=1", "a=2"])
    Traceback (most recent call last):
    ...
    coalform.errors.InvalidParameterError: --param a: given more than once ('1' and '2')
    """
    params: dict[str, str] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        key = key.strip()
        if not sep or not key:
            raise InvalidParameterError(f"--param {pair!r}: use KEY=VALUE")
        if key in params:  # silently keeping the last one hides a typo
            raise InvalidParameterError(
                f"--param {key}: given more than once ({params[key]!r} and {value.strip()!r})",
                param=key,
            )
        params[key] = value.strip()
    return params


def parse_param_value(raw: Any, hint: Any) -> Any:
    """Convert ``raw`` (often a string) to the annotated type ``hint``.

    Supports ``int`` (within int64: ``|x| < 2**63``), ``float`` (finite: ``nan`` and ``inf``
    are refused, as is a decimal that overflows, like ``1e400``), ``bool``, ``str``,
    ``Literal[...]`` and ``X | None`` (``none``, ``null`` or empty for None). Bounds and
    choices are the field's metadata, checked when the parameters are built
    (:func:`check_params`).

    Examples
    --------
    >>> parse_param_value("2.5", float), parse_param_value("none", int | None)
    (2.5, None)
    >>> parse_param_value("inf", float)
    Traceback (most recent call last):
    ...
    ValueError: must be a finite number, got 'inf'
    """
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if raw is None or (isinstance(raw, str) and raw.lower() in ("none", "null", "")):
            return None
        return parse_param_value(raw, args[0])
    if origin is typing.Literal:
        allowed = typing.get_args(hint)
        if raw not in allowed:
            raise ValueError(f"must be one of {', '.join(map(str, allowed))}, got {raw!r}")
        return raw
    if hint is bool:
        if isinstance(raw, bool):
            return raw
        text = str(raw).strip().lower()
        if text in ("1", "true", "yes", "on"):
            return True
        if text in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"must be true or false, got {raw!r}")
    if hint is int:
        if isinstance(raw, bool) or isinstance(raw, float):
            raise ValueError(f"must be an integer, got {raw!r}")
        if isinstance(raw, int):
            value = raw
        else:
            text = str(raw).strip()
            if len(text.lstrip("+-")) > 19:  # beyond int64 (and no huge int parsing)
                raise ValueError(f"must be an integer with |x| < 2**63, got {text[:24]!r}...")
            try:
                value = int(text)
            except ValueError:
                raise ValueError(f"must be an integer, got {raw!r}") from None
        if not -_INT64 < value < _INT64:
            raise ValueError(f"must be an integer with |x| < 2**63, got {value}")
        return value
    if hint is float:
        if isinstance(raw, bool):
            raise ValueError(f"must be a number, got {raw!r}")
        if isinstance(raw, int | float):
            try:
                number = float(raw)
            except OverflowError:
                raise ValueError(f"must be a finite number, got {raw!r}") from None
        else:
            try:
                number = float(str(raw).strip())
            except ValueError:
                raise ValueError(f"must be a number, got {raw!r}") from None
        if not math.isfinite(number):
            raise ValueError(f"must be a finite number, got {raw!r}")
        return number
    if hint is str:
        return str(raw)
    raise TypeError(f"unsupported parameter type {hint!r}")
