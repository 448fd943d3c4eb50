"""Command-line flags made from dataclass fields, so that a default and its explanation exist once.

A field documents itself CleanRL's way, with a string right under it:

    eval_every: int = 10
    \"\"\"deterministic evaluation every K iterations (0: only at the end)\"\"\"

`field_docs` reads those strings from the class's source, `add_field_flag` turns a field into a
flag whose type, default and help come from the field, and `describe_fields` lists every field of
an instance (`tadpol train --help` shows each agent's preset so).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import textwrap


@functools.cache
def field_docs(cls) -> dict[str, str]:
    """{field name: the string written right under it} for a dataclass (and its bases)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):
            continue
        body = tree.body[0].body
        for node, after in zip(body, body[1:]):
            if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                    and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                    and isinstance(after.value.value, str)):
                docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def field_default(cls, name: str):
    field = next(f for f in dataclasses.fields(cls) if f.name == name)
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    raise ValueError(f"{cls.__name__}.{name} has no default")


def field_help(cls, name: str, default=True) -> str:
    """The field's docstring, with its default appended (default=False, or a default of None,
    which the docstring explains: without)."""
    doc = field_docs(cls).get(name, "")
    if not default or field_default(cls, name) is None:
        return doc
    return f"{doc} (default {field_default(cls, name)})" if doc else f"default {field_default(cls, name)}"


def add_field_flag(group, cls, name: str, flag: str | None = None, **kwargs) -> argparse.Action:
    """`--flag` for field `name` of dataclass `cls`: its type and default, its docstring as help.
    `flag` defaults to the field's name with dashes; keyword arguments go to add_argument."""
    default = field_default(cls, name)
    flag = flag or "--" + name.replace("_", "-")
    if isinstance(default, bool):
        kwargs.setdefault("action", argparse.BooleanOptionalAction)
    else:
        kwargs.setdefault("type", type(default))
    kwargs.setdefault("default", default)
    kwargs.setdefault("help", field_help(cls, name))
    kwargs.setdefault("dest", name)
    return group.add_argument(flag, **kwargs)


def describe_fields(instance) -> list[str]:
    """One line per field of a dataclass instance: `name (type, value): docstring`."""
    docs = field_docs(type(instance))
    hints = {f.name: f.type for f in dataclasses.fields(instance)}
    return [f"{name} ({hints[name]}, {getattr(instance, name)!r}): {docs.get(name, '')}".rstrip(": ")
            for name in hints]
