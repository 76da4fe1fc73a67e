"""What a cached simulation result depends on: a digest of the code that computed it.

The tune study's run records and the healthy twin's cached curves are keyed on this digest, so a change of
what the code computes makes a new run. It hashes each Python file's syntax tree with its docstrings left out
(``ast.dump``: no comments, no layout, no line numbers), so editing a docstring, a comment or the formatting
keeps every cached result; a file that does not parse, or is not Python, counts by its bytes, and a missing
file as empty.
"""

from __future__ import annotations

import ast
import functools
import hashlib
from collections.abc import Iterable
from pathlib import Path

_DOCUMENTED = (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)


@functools.lru_cache(maxsize=512)  # a tune study digests the same files for every run
def code_text(source: bytes) -> bytes:
    """Return what of one Python file's source a result can depend on (the module docstring explains)."""
    try:
        tree = ast.parse(source)
    except (SyntaxError, ValueError):
        return source
    for node in ast.walk(tree):
        if isinstance(node, _DOCUMENTED):
            body = node.body
            first = body[0] if body else None
            if (
                isinstance(first, ast.Expr)
                and isinstance(first.value, ast.Constant)
                and isinstance(first.value.value, str)
            ):
                node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree).encode()


def code_digest(files: Iterable[str], root: Path) -> str:
    """SHA-256 over the named files (paths relative to ``root``): each path and its :func:`code_text`."""
    h = hashlib.sha256()
    for rel in sorted(files):
        path = root / rel
        raw = path.read_bytes() if path.exists() else b""
        h.update(rel.encode() + b"\0" + (code_text(raw) if rel.endswith(".py") else raw) + b"\0")
    return h.hexdigest()
