"""Configuration: one dataclass per stage, one loader that validates and raises, TOML on disk.

Each stage's settings are a frozen dataclass whose fields carry their documentation and their
allowed values in ``metadata`` (built with :func:`setting`). :func:`from_dict` builds a config
from nested dicts (a TOML file's tables), raising :class:`~rangefuse.InvalidInputError` that
names the key (``align.min_fitness``) on an unknown key, a wrong type or a value out of range:
nothing is silently fixed. :func:`dump_toml` writes a config with every key commented
(``rangefuse dump-config``).

Later commands register their own top-level config with :func:`register` so that
``rangefuse dump-config <command>`` knows them.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Callable, Dict, Mapping, Optional, Sequence, Type, TypeVar, Union

from .errors import InvalidInputError

T = TypeVar("T")

_REGISTRY: Dict[str, Type[Any]] = {}


def setting(
    default: Any,
    doc: str,
    *,
    choices: Optional[Sequence[Any]] = None,
    minimum: Optional[float] = None,
    maximum: Optional[float] = None,
    exclusive_minimum: bool = False,
) -> Any:
    """A dataclass field with its documentation and its allowed values."""
    meta = {
        "doc": doc, "choices": choices, "minimum": minimum, "maximum": maximum,
        "exclusive_minimum": exclusive_minimum,
    }  # fmt: skip
    if isinstance(default, (list, dict)):
        return dataclasses.field(default_factory=lambda: type(default)(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def register(command: str) -> Callable[[Type[T]], Type[T]]:
    """Class decorator: ``cls`` is the top-level config of ``command`` (for dump-config)."""

    def deco(cls: Type[T]) -> Type[T]:
        _REGISTRY[command] = cls
        return cls

    return deco


def registered() -> Dict[str, Type[Any]]:
    """The registered top-level configs, by command name."""
    return dict(_REGISTRY)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_value(name: str, value: Any, f: dataclasses.Field, default: Any) -> Any:
    meta = f.metadata
    if dataclasses.is_dataclass(default):
        if not isinstance(value, Mapping):
            raise InvalidInputError(f"config `{name}` must be a table, got {value!r}")
        return from_dict(type(default), value, prefix=name + ".")
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise InvalidInputError(f"config `{name}` must be true or false, got {value!r}")
    elif isinstance(default, float) or (default is None and isinstance(value, (int, float))):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InvalidInputError(f"config `{name}` must be a number, got {value!r}")
        value = float(value) if isinstance(default, float) else value
        if not math.isfinite(value):
            raise InvalidInputError(f"config `{name}` must be finite, got {value!r}")
    elif isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise InvalidInputError(f"config `{name}` must be an integer, got {value!r}")
    elif isinstance(default, str):
        if not isinstance(value, str):
            raise InvalidInputError(f"config `{name}` must be a string, got {value!r}")
    elif isinstance(default, (list, tuple)):
        if not isinstance(value, (list, tuple)):
            raise InvalidInputError(f"config `{name}` must be a list, got {value!r}")
        numbers = bool(default) and all(_is_number(d) for d in default)
        if numbers and not (value and all(_is_number(v) and math.isfinite(v) for v in value)):
            raise InvalidInputError(
                f"config `{name}` must be a non-empty list of finite numbers, got {value!r}"
            )
        value = type(default)(value)
    if meta.get("choices") is not None and value not in meta["choices"]:
        raise InvalidInputError(
            f"config `{name}` must be one of {list(meta['choices'])}, got {value!r}"
        )
    lo, hi = meta.get("minimum"), meta.get("maximum")
    nums = value if isinstance(value, (list, tuple)) else [value]
    for v in nums:
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            if lo is not None and (v < lo or (meta.get("exclusive_minimum") and v <= lo)):
                op = ">" if meta.get("exclusive_minimum") else ">="
                raise InvalidInputError(f"config `{name}` must be {op} {lo}, got {value!r}")
            if hi is not None and v > hi:
                raise InvalidInputError(f"config `{name}` must be <= {hi}, got {value!r}")
    return value


def from_dict(cls: Type[T], data: Mapping[str, Any], *, prefix: str = "") -> T:
    """Build ``cls`` from nested dicts; unknown keys and bad values raise InvalidInputError."""
    if not isinstance(data, Mapping):
        raise InvalidInputError(f"config `{prefix.rstrip('.') or 'root'}` must be a table")
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise InvalidInputError(
            f"unknown config key `{prefix}{unknown[0]}` (known: {', '.join(sorted(fields))})"
        )
    defaults = cls()
    kwargs = {}
    for key, value in data.items():
        kwargs[key] = _check_value(prefix + key, value, fields[key], getattr(defaults, key))
    try:
        return dataclasses.replace(defaults, **kwargs)  # type: ignore[type-var]
    except (TypeError, ValueError) as exc:  # __post_init__ cross-field checks
        raise InvalidInputError(f"config {prefix.rstrip('.') or 'root'}: {exc}") from exc


def to_dict(cfg: Any) -> Dict[str, Any]:
    """The config as nested plain dicts (the inverse of :func:`from_dict`)."""
    out: Dict[str, Any] = {}
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        out[f.name] = (
            to_dict(v) if dataclasses.is_dataclass(v) else (list(v) if isinstance(v, tuple) else v)
        )
    return out


def override(cfg: T, dotted: Mapping[str, Any]) -> T:
    """A copy of ``cfg`` with ``{"fine.threshold_m": 0.05, ...}`` applied (None values skipped)."""
    tree = to_dict(cfg)
    for key, value in dotted.items():
        if value is None:
            continue
        node = tree
        *parents, leaf = key.split(".")
        for i, p in enumerate(parents):
            if not isinstance(node.get(p), dict):
                raise InvalidInputError(
                    f"unknown config table `{'.'.join(parents[: i + 1])}` in `{key}`"
                )
            node = node[p]
        node[leaf] = value
    return from_dict(type(cfg), tree)


S = TypeVar("S", bound="Settings")


class Settings:
    """The methods every top-level config dataclass shares (mix in before ``@dataclass``)."""

    @classmethod
    def from_dict(cls: Type[S], data: Mapping[str, Any]) -> S:
        """Build from nested dicts; an unknown key or bad value raises InvalidInputError."""
        return from_dict(cls, data)

    @classmethod
    def load(cls: Type[S], path: Union[str, Path]) -> S:
        """Read a TOML file (as ``rangefuse dump-config <command>`` writes)."""
        return load(cls, path)

    def to_dict(self) -> Dict[str, Any]:
        """Nested plain dicts (the inverse of :meth:`from_dict`)."""
        return to_dict(self)

    def replace(self: S, **dotted: Any) -> S:
        """A validated copy with ``{"fine.threshold_m": 0.05}``-style keys applied (``__``
        also works for ``.``; None values are skipped)."""
        return override(self, {k.replace("__", "."): v for k, v in dotted.items()})


def _toml_loads(text: str, *, where: str = "TOML") -> Dict[str, Any]:
    """Parse TOML text (tomllib, or tomli before Python 3.11); a syntax error is a ValueError."""
    try:
        import tomllib  # Python >= 3.11
    except ImportError:  # pragma: no cover - Python < 3.11
        try:
            import tomli as tomllib  # type: ignore[no-redef]
        except ImportError:
            from .errors import MissingDependencyError

            raise MissingDependencyError(
                f"{where}: reading TOML on Python < 3.11 needs tomli (pip install tomli)"
            ) from None
    return tomllib.loads(text)


def load(cls: Type[T], path: Union[str, Path]) -> T:
    """Read a TOML config file into ``cls``, validating every key."""
    from .io import _check_readable

    p = _check_readable(path)
    try:
        data = _toml_loads(p.read_text(encoding="utf-8"), where=str(p))
    except (ValueError, UnicodeDecodeError) as exc:
        from .errors import FileFormatError

        raise FileFormatError(f"{p}: not valid TOML ({exc})") from exc
    return from_dict(cls, data)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {v!r}")


def _doc_lines(f: dataclasses.Field) -> str:
    doc = f.metadata.get("doc", "")
    if f.metadata.get("choices") is not None:
        doc += f" One of: {', '.join(str(c) for c in f.metadata['choices'])}."
    return "\n".join("# " + line for line in doc.splitlines()) + "\n"


def dump_toml(cfg: Any, *, title: str = "") -> str:
    """The config as TOML with every key preceded by its documentation as a comment.

    A key whose value is None (no value) is written commented out.
    """
    out = [f"# {title}\n" if title else ""]
    doc = (type(cfg).__doc__ or "").strip().splitlines()
    if doc:
        out.append(f"# {doc[0]}\n")
    tables = []
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v):
            tables.append((f, v))
            continue
        out.append(_doc_lines(f))
        out.append(f"# {f.name} = <unset>\n" if v is None else f"{f.name} = {_toml_value(v)}\n")
    for f, sub in tables:
        out.append(f"\n[{f.name}]\n")
        out.append(_doc_lines(f))
        for g in dataclasses.fields(sub):
            v = getattr(sub, g.name)
            out.append(_doc_lines(g))
            out.append(f"# {g.name} = <unset>\n" if v is None else f"{g.name} = {_toml_value(v)}\n")
    return "".join(out)


__all__ = ["dump_toml", "from_dict", "load", "override", "register", "registered", "setting",
           "to_dict"]  # fmt: skip
