"""Command-line plumbing shared by every `zenav` command: flags derived from the settings
dataclasses, one-line errors (exit 2), and the version line.

Flags from dataclasses: `add_dataclass_flags(parser, AlgoConfig, "algo")` adds one flag per
field (`batch_size` -> `--batch-size`, bools as `--bf16/--no-bf16`), typed from the field's
annotation, with the field's docstring as help; `dataclass_flags(args, "algo")` gives back the
ones that were given, as a dict for the [algo] table. So every [algo] and [learner] key can be
set from the command line and a new field gets its flag without another line here.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import platform
import sys
import textwrap
import types
import typing
from importlib.metadata import PackageNotFoundError, version
from typing import Any


def versions_line() -> str:
    """`zenav X (torch Y, numpy Z, Python W)`, read from package metadata (nothing heavy is imported)."""

    def of(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "not installed"

    return f"zenav {of('zenav')} (torch {of('torch')}, numpy {of('numpy')}, Python {platform.python_version()})"


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line on stderr (`zenav train: error: ...`) and exit 2."""

    def error(self, message: str) -> typing.NoReturn:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of a dataclass (the project's attribute-docstring style)."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError, SyntaxError):
        return {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    docs: dict[str, str] = {}
    for node, after in zip(body, body[1:] + [None]):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(after, ast.Expr) \
                and isinstance(after.value, ast.Constant) and isinstance(after.value.value, str):
            docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def _scalar(kind: type):
    """An argparse `type` for `kind` whose error names the flag's expected kind."""

    def parse(text: str):
        try:
            return kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {'an integer' if kind is int else 'a number'}, got {text!r}") from None

    parse.__name__ = kind.__name__
    return parse


def _widths(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers such as 256,256, got {text!r}") from None


def add_dataclass_flags(parser: argparse.ArgumentParser, cls: type, prefix: str, skip: set[str] | frozenset[str] = frozenset(),
                        title: str | None = None, shown_defaults: dict[str, str] | None = None) -> None:
    """One flag per field of `cls` (except `skip`), stored as `<prefix>.<field>`, default None (= not given).

    `shown_defaults`: the default a field's help names where the command fills in another value than
    the dataclass's own (e.g. a run's bf16, chosen by the hardware)."""
    group = parser.add_argument_group(title or f"{cls.__name__} settings")
    docs = field_docs(cls)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip or f.name.startswith("_"):
            continue
        hint = hints[f.name]
        optional = False
        if typing.get_origin(hint) in (typing.Union, types.UnionType):
            args = [a for a in typing.get_args(hint) if a is not type(None)]
            optional, hint = len(args) < len(typing.get_args(hint)), args[0]
        flag = "--" + f.name.replace("_", "-")
        default = f.default if f.default is not dataclasses.MISSING else None
        doc = docs.get(f.name, "")
        shown = "set by algo/profile" if default is None and not optional else default
        shown = (shown_defaults or {}).get(f.name, shown)
        help_text = f"{doc} (default: {shown})".replace("%", "%%")
        kwargs: dict[str, Any] = {"dest": f"{prefix}.{f.name}", "default": None, "help": help_text}
        if hint is bool:
            group.add_argument(flag, action=argparse.BooleanOptionalAction, **kwargs)
        elif hint in (int, float):
            group.add_argument(flag, type=_scalar(hint), metavar=hint.__name__.upper(), **kwargs)
        elif hint is str:
            group.add_argument(flag, metavar="TEXT", **kwargs)
        elif typing.get_origin(hint) is tuple:
            group.add_argument(flag, type=_widths, metavar="N,N,...", **kwargs)
        # other kinds (nested tables, dicts) stay TOML-only


def dataclass_flags(args: argparse.Namespace, prefix: str) -> dict[str, Any]:
    """The `<prefix>.<field>` flags that were given, as {field: value}."""
    head = prefix + "."
    return {k[len(head):]: v for k, v in vars(args).items() if k.startswith(head) and v is not None}


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    value = _scalar(int)(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def nonnegative_int(text: str) -> int:
    value = _scalar(int)(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def positive_float(text: str) -> float:
    value = _scalar(float)(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {value}")
    return value


def int_list(text: str) -> tuple[int, ...]:
    """argparse type: comma-separated integers (`--seeds 0,1,2`)."""
    try:
        values = tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers such as 0,1,2, got {text!r}") from None
    return values


def choice_list(choices: tuple[str, ...], name: str):
    """argparse type: a comma-separated subset of `choices` (`--algos sac,td3`)."""

    def parse(text: str) -> tuple[str, ...]:
        values = tuple(part.strip() for part in text.split(","))
        bad = [v for v in values if v not in choices]
        if bad:
            raise argparse.ArgumentTypeError(f"unknown {name} {', '.join(map(repr, bad))}; valid: {', '.join(choices)}")
        return values

    parse.__name__ = "list"
    return parse


def key_values(text: str) -> tuple[str, str]:
    """argparse type: KEY=VALUE."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    return key.strip(), value.strip()


def print_error(command: str, err: BaseException) -> None:
    """One line: `zenav <command>: error: <message>` (the first line of the message)."""
    text = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    print(f"zenav {command}: error: {text}", file=sys.stderr)
