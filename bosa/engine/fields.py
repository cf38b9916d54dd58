"""Every `--set` key of a run with its type, default and meaning (`bosa train --show-config`).

A field's meaning is the trailing ``# comment`` on its line in the dataclass's source, so the
configs document themselves where they are defined; a field without one has no meaning listed.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import io
import textwrap
import tokenize
import typing


def comments(cls) -> dict[str, str]:
    """Field name -> the trailing comment of its definition, the most derived class's first."""
    found: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        try:
            source = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):  # a class made at run time (`dataclasses.make_dataclass`)
            continue
        on_line = {t.start[0]: t.string.lstrip("#").strip() for t in tokenize.generate_tokens(io.StringIO(source).readline) if t.type == tokenize.COMMENT}
        (node,) = ast.parse(source).body
        for item in node.body:
            if isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name) and on_line.get(item.end_lineno):
                found[item.target.id] = on_line[item.end_lineno]
    return found


def _type_name(hint) -> str:
    return hint.__name__ if isinstance(hint, type) else str(hint).replace("typing.", "")


def describe(instance) -> list[tuple[str, str, str, str]]:
    """(key, type, value, meaning) of every field of a config dataclass instance."""
    cls = type(instance)
    hints, meaning = typing.get_type_hints(cls), comments(cls)
    return [(f.name, _type_name(hints[f.name]), repr(getattr(instance, f.name)), meaning.get(f.name, "")) for f in dataclasses.fields(cls)]
