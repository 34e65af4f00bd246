"""Command-line options generated from a config's settings: one source for name, type, allowed
values, default and help.

A command lists the settings it exposes as :class:`Option` rows (``Option("--threshold",
"fine.threshold_m", "M")``); :func:`add_setting_options` turns each into an argparse option
whose type and choices come from the setting's field, whose help is the first sentence of the
setting's documentation, and whose default is printed from the config class itself, so a
default can never drift from the one the pipeline uses. The option stores its value under
``setting:<key>``; :func:`setting_overrides` collects what was given (plus every ``--set
KEY=VALUE``) as the dotted overrides of :meth:`rangefuse.config.Settings.replace`, which
validates them and names the key of a bad value. Adding an option to a command is one row.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import string
import typing
from dataclasses import dataclass
from typing import Any, Dict, Optional, Sequence, Tuple, Type

_PREFIX = "setting:"
_UNSET: Any = object()


@dataclass(frozen=True)
class Option:
    """One command-line option bound to one setting.

    Attributes
    ----------
    flag : str
        The option as typed (``"--threshold"``).
    key : str
        The setting's dotted key in the config (``"fine.threshold_m"``).
    metavar : str, optional
        The value's placeholder in the help (``"M"``); none for a flag.
    const : object, optional
        For a flag that takes no value: the value it sets (``False`` for ``--no-figures``).
    help : str, optional
        Help in place of the first sentence of the setting's documentation.
    nargs : int, optional
        For a list setting: how many values the option takes (``--up X Y Z``: 3).
    type : callable, optional
        The type of each value, where the setting's default does not tell it (a list, or
        unset by default).
    """

    flag: str
    key: str
    metavar: Optional[str] = None
    const: Any = _UNSET
    help: Optional[str] = None
    nargs: Optional[int] = None
    type: Any = None


def _field(cls: Type[Any], key: str) -> Tuple[dataclasses.Field, Any]:
    """The dataclass field of ``key`` in ``cls`` and its default value."""
    obj: Any = cls()
    *parents, leaf = key.split(".")
    for p in parents:
        obj = getattr(obj, p)
    fields = {f.name: f for f in dataclasses.fields(obj)}
    if leaf not in fields:
        raise KeyError(f"{cls.__name__} has no setting `{key}`")
    return fields[leaf], getattr(obj, leaf)


def _value_type(f: dataclasses.Field, default: Any, owner: Any) -> Any:
    if isinstance(default, bool):
        return None
    if isinstance(default, (int, float, str)):
        return type(default)
    hint = typing.get_type_hints(owner).get(f.name)  # Optional[int] of an unset default
    for t in (int, float, str):
        if t in typing.get_args(hint) or hint is t:
            return t
    raise TypeError(f"setting `{f.name}` has no command-line form (a list or a table)")


def first_sentence(doc: str) -> str:
    """The setting documentation's first sentence, on one line, without its full stop: up to a
    full stop outside brackets that ends the text or is followed by a capital (not ``eq. (13)``).
    """
    text = " ".join(doc.split())
    depth = 0
    for i, ch in enumerate(text):
        depth += {"(": 1, ")": -1}.get(ch, 0)
        if (
            ch == "."
            and depth == 0
            and (
                text[i + 1 : i + 2] in ("",)
                or text[i + 1 : i + 3] in tuple(" " + c for c in string.ascii_uppercase)
            )
        ):
            return text[:i]
    return text


def _default_text(default: Any) -> str:
    if default is None:
        return "unset"
    if isinstance(default, bool):
        return "on" if default else "off"
    return str(default)


def add_setting_options(
    group: Any, cls: Type[Any], options: Sequence[Option], *, dest_prefix: str = _PREFIX
) -> None:
    """Add one argparse option per row of ``options`` to ``group`` (a parser or a group).

    Parameters
    ----------
    group : argparse.ArgumentParser or argument group
        Where the options go.
    cls : type
        The config dataclass the keys belong to (its defaults are the help's defaults).
    options : sequence of Option
        The rows.
    dest_prefix : str
        Prefix of the namespace attribute: ``setting:`` (unset options are None, and
        :func:`setting_overrides` collects the given ones), or another (the attribute is the
        setting's default when the option is not given, for a command that reads it itself).
    """
    for opt in options:
        f, default = _field(cls, opt.key)
        owner = cls()
        for p in opt.key.split(".")[:-1]:
            owner = getattr(owner, p)
        text = opt.help or first_sentence(f.metadata.get("doc", ""))
        dest = dest_prefix + opt.key
        if opt.const is not _UNSET:
            group.add_argument(
                opt.flag, action="store_const", const=opt.const, dest=dest,
                help=f"{text} (sets {opt.key} = {_default_text(opt.const)}; "
                f"default {_default_text(default)})",
            )  # fmt: skip
            continue
        value_type = opt.type or _value_type(f, default, type(owner))
        kwargs: Dict[str, Any] = {"type": value_type, "dest": dest}
        if opt.nargs is not None:
            kwargs["nargs"] = opt.nargs
        if dest_prefix != _PREFIX:
            kwargs["default"] = default
        if f.metadata.get("choices") is not None:
            kwargs["choices"] = tuple(f.metadata["choices"])
        else:
            kwargs["metavar"] = opt.metavar
        where = f"; {opt.key}" if dest_prefix == _PREFIX else ""
        group.add_argument(
            opt.flag, help=f"{text} (default {_default_text(default)}{where})", **kwargs
        )


def add_set_option(group: Any, command: str) -> None:
    """``--set KEY=VALUE``: any setting of the command's config, repeatable."""
    group.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", dest="settings_set",
        help=f"any setting by its dotted key, the value as in TOML; repeatable; every key, "
        f"with its default: rangefuse dump-config {command}",
    )  # fmt: skip


def _parse_value(text: str, item: str) -> Any:
    from ..config import _toml_loads
    from ..errors import InvalidInputError

    try:
        return _toml_loads(f"v = {text}")["v"]
    except ValueError:
        if re.fullmatch(r"[A-Za-z_][\w-]*", text):
            return text  # a bare word: a string choice (--set align.robust=huber)
        raise InvalidInputError(f"`--set {item}`: {text!r} is not a TOML value") from None


def setting_overrides(args: argparse.Namespace) -> Dict[str, Any]:
    """The dotted overrides the options and ``--set`` gave (options win over ``--set``)."""
    from ..errors import InvalidInputError

    out: Dict[str, Any] = {}
    for item in getattr(args, "settings_set", None) or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise InvalidInputError(f"`--set {item}`: expected KEY=VALUE")
        out[key.strip()] = _parse_value(value.strip(), item)
    for name, value in vars(args).items():
        if name.startswith(_PREFIX) and value is not None:
            out[name[len(_PREFIX) :]] = value
    return out


__all__ = ["Option", "add_set_option", "add_setting_options", "first_sentence",
           "setting_overrides"]  # fmt: skip
