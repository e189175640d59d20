"""Argument parsing from a ``@dataclass``: one flag per field, its help the field's docstring."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import itertools
import textwrap
import types
import typing
from typing import Any, TypeVar

T = TypeVar("T")


def field_docs(cls: type) -> dict[str, str]:
    """The docstring written under each annotated field of ``cls``'s class body and of the
    dataclasses it inherits from (a field's own class wins)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if dataclasses.is_dataclass(klass):
            docs |= _own_field_docs(klass)
    return docs


def _own_field_docs(cls: type) -> dict[str, str]:
    """The docstring under each annotated field written in ``cls``'s own class body."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs: dict[str, str] = {}
    for node, following in itertools.pairwise(body):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(following, ast.Expr)
            and isinstance(following.value, ast.Constant)
            and isinstance(following.value.value, str)
        ):
            docs[node.target.id] = " ".join(following.value.value.split())
    return docs


def _scalar_type(annotation: Any) -> tuple[type, bool]:
    """(element type, optional?) of a field annotation like ``int``, ``float | None``, ``str``."""
    args = typing.get_args(annotation)
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        return inner[0], True
    return annotation, False


def build_parser(cls: type, description: str) -> argparse.ArgumentParser:
    """An ``ArgumentParser`` with ``--field-name`` for every field of the dataclass ``cls``."""
    parser = argparse.ArgumentParser(description=description, formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    docs = field_docs(cls)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        flag = "--" + f.name.replace("_", "-")
        kind, optional = _scalar_type(hints[f.name])
        help_text = docs.get(f.name, "")
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc,operator]
        if kind is bool:
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=default, help=help_text)
        elif typing.get_origin(kind) is tuple:
            elem = typing.get_args(kind)[0]
            parser.add_argument(flag, type=elem, nargs="+", default=default, help=help_text)
        else:
            parser.add_argument(flag, type=kind, default=default, help=help_text + (" (optional)" if optional else ""))
    return parser


def parse(cls: type[T], description: str, argv: list[str] | None = None) -> T:
    """Parse ``argv`` (default ``sys.argv[1:]``) into an instance of the dataclass ``cls``."""
    namespace = build_parser(cls, description).parse_args(argv)
    values = vars(namespace)
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        if isinstance(values[f.name], list):
            values[f.name] = tuple(values[f.name])
    return cls(**values)


def run_cli(entry: typing.Callable[[], Any]) -> Any:
    """Run a console entry point: bad arguments, configs, checkpoints and files end the
    process with ``error: ...`` on stderr and exit status 2 instead of a traceback."""
    import sys

    import circumspect
    from circumspect_train.checkpoint import CheckpointError

    try:
        return entry()
    except (ValueError, OSError, CheckpointError, circumspect.CircumspectError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
