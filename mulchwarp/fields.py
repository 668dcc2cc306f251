"""Config fields that describe themselves: SI name, CLI flag, CLI unit and factor, help.

A config dataclass declares each input once, with :func:`param`::

    width_m: float = param(0.02, "--width-mm", MM, "strip width W [mm]")

and everything else is derived from that one declaration: the command-line flag
(value times ``factor`` gives SI), the TOML keys (the SI name, or the name with a
unit suffix, see :mod:`mulchwarp.config`), and the generated config reference
(``docs/config.md``, :func:`field_table`).
"""

from __future__ import annotations

import dataclasses

MM = 1e-3
MM_PER_MIN = 1e-3 / 60.0
MPA = 1e6

# metadata keys
FLAG, FACTOR, HELP, KIND, GROUP = "flag", "factor", "help", "kind", "group"


def param(default, flag: str | None = None, factor: float | None = 1.0, help: str = "", kind: str = "auto", group: str = "film"):  # noqa: A002
    """A dataclass field with its CLI flag, CLI-to-SI factor, help text and value kind.

    ``kind``: "positive", "nonnegative", "any" (numbers), "int", "str", "table", "bool", or
    "auto" (from the default's type). ``group`` groups flags in ``--help`` ("protocol",
    "film", "law", "numerics").
    """
    meta = {FLAG: flag, FACTOR: factor, HELP: help, KIND: kind, GROUP: group}
    if isinstance(default, (list, dict, set)):
        return dataclasses.field(default_factory=lambda: type(default)(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def field_default(f):
    """A dataclass field's default (its factory's value for a list or dict), or ``dataclasses.MISSING`` if it has none."""
    if f.default is not dataclasses.MISSING:
        return f.default
    return f.default_factory() if f.default_factory is not dataclasses.MISSING else dataclasses.MISSING


def flag_fields(cls) -> list:
    """The fields of config class ``cls`` that have a command-line flag, in declaration order."""
    return [f for f in dataclasses.fields(cls) if f.metadata.get(FLAG)]


def flag_of(cls, name: str) -> str | None:
    """The command-line flag of field ``name`` of ``cls`` (None: no flag)."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            return f.metadata.get(FLAG)
    return None


def field_table(cls) -> str:
    """A Markdown table of every field of ``cls``: TOML key (SI), default, flag, help."""
    rows = ["| TOML key (SI) | default | flag | meaning |", "|---|---|---|---|"]
    for f in dataclasses.fields(cls):
        default = field_default(f)
        default = "" if default is dataclasses.MISSING else default
        flag = f.metadata.get(FLAG) or ""
        rows.append(f"| `{f.name}` | `{default!r}` | `{flag}` | {f.metadata.get(HELP, '')} |" if flag else
                    f"| `{f.name}` | `{default!r}` | | {f.metadata.get(HELP, '')} |")  # fmt: skip
    return "\n".join(rows)
