"""Griffe extension: a doctest outside an ``Examples`` section is shown as code; reST roles too.

numpy-style docstrings turn the ``>>>`` lines of an ``Examples`` section into code blocks.
Elsewhere (a short docstring's example) Markdown would read them as nested block quotes,
and an output such as ``[True, True]`` after a ``[...]`` line as a cross-reference. This
extension fences each such block (``>>>`` lines, their ``...`` continuations and their output,
up to a blank line) as ``pycon`` code before the docstring is parsed. The docstrings' Sphinx
roles (``:func:`plan_static` ``, ``:class:`~needlesteer.planning.PlanResult` ``) become
inline code. It changes what the site shows, never the source.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

_EXAMPLES = {"examples", "example"}
_ROLE = re.compile(r":(?:py:)?[a-z]+:`~?([^`]+)`")


def fence_doctests(text: str) -> str:
    """Fence the doctest blocks of a docstring that lie outside its Examples section."""
    lines = text.splitlines()
    out: list[str] = []
    section = ""
    fenced = False
    indent = ""
    for i, line in enumerate(lines):
        stripped = line.strip()
        following = lines[i + 1].strip() if i + 1 < len(lines) else ""
        if stripped and following and set(following) == {"-"} and not fenced:
            section = stripped.lower()  # a numpy section header, underlined
        if fenced and not stripped:
            out.append(f"{indent}```")
            fenced = False
        elif not fenced and stripped.startswith(">>>") and section not in _EXAMPLES:
            indent = line[: len(line) - len(line.lstrip())]
            out.append(f"{indent}```pycon")
            fenced = True
        out.append(line)
    if fenced:
        out.append(f"{indent}```")
    return "\n".join(out)


class DoctestsAsCode(griffe.Extension):
    """Fence bare doctests in every docstring griffe loads."""

    def on_instance(self, *, obj: griffe.Object, **kwargs: Any) -> None:
        if obj.docstring is None:
            return
        if ">>>" in obj.docstring.value:
            obj.docstring.value = fence_doctests(obj.docstring.value)
        obj.docstring.value = _ROLE.sub(r"`\1`", obj.docstring.value)
