"""Generated blocks in the docs: figures a command measured, written by that command.

A block is the text between ``<!-- begin generated: NAME -->`` and
``<!-- end generated: NAME -->`` in a Markdown file. The command that measures the
figures writes the whole block (its first line names the command and the commit it ran
at); the text outside the blocks is the writer's and is kept. Tests read a block back
(:func:`read_block`, :func:`parse_table`) and compare its figures with what the code
gives today, so a figure the code no longer gives fails a test instead of going stale.
"""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

from .errors import PlannerError
from .files import atomic_write

__all__ = ["DocBlockError", "markers", "commit_of", "write_block", "read_block",
           "parse_table", "stamp"]


class DocBlockError(PlannerError):
    """A generated block is missing, unterminated or malformed."""


def markers(name: str) -> tuple[str, str]:
    """The (begin, end) comment lines of the block ``name`` (letters, digits, ``-_.``)."""
    if not re.fullmatch(r"[A-Za-z0-9_.-]+", name):
        raise DocBlockError(f"block name {name!r}: letters, digits and -_. only")
    return f"<!-- begin generated: {name} -->", f"<!-- end generated: {name} -->"


def commit_of(where: str | os.PathLike[str] | None = None) -> str:
    """The short commit of the checkout at ``where`` (this file's by default), with
    ``+changes`` when its tracked files other than the docs (``*.md``, ``*.png``: what the
    commands write) differ from it; ``unknown`` outside git."""
    cwd = Path(where) if where is not None else Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=cwd, text=True,
                              capture_output=True, check=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=cwd, text=True, capture_output=True, check=True,
                               timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    changed = [line[3:] for line in dirty.splitlines()
               if not line[3:].strip('"').endswith((".md", ".png"))]
    return head + ("+changes" if changed else "")


def stamp(command: str, commit: str | None = None) -> str:
    """The first line of a block: the command that wrote it and the commit it ran at."""
    return f"Written by `{command}` at commit {commit or commit_of()}."


def _span(text: str, name: str) -> tuple[int, int] | None:
    begin, end = markers(name)
    a = text.find(begin)
    if a < 0:
        if end in text:
            raise DocBlockError(f"block {name}: an end marker without its begin")
        return None
    b = text.find(end, a)
    if b < 0:
        raise DocBlockError(f"block {name}: begun but never ended")
    return a, b + len(end)


def write_block(path: str | os.PathLike[str], name: str, body: str, command: str,
                commit: str | None = None) -> None:
    """Replace block ``name`` of ``path`` with ``body`` under a :func:`stamp` line (the
    block is appended at the end of the file if it has none); atomic."""
    path = Path(path)
    old = path.read_text(encoding="utf-8") if path.exists() else ""
    begin, end = markers(name)
    block = f"{begin}\n{stamp(command, commit)}\n\n{body.strip()}\n{end}"
    span = _span(old, name)
    if span is None:
        new = old.rstrip("\n") + ("\n\n" if old.strip() else "") + block + "\n"
    else:
        new = old[: span[0]] + block + old[span[1]:]
    mode = path.stat().st_mode & 0o777 if path.exists() else 0o644

    def write(tmp: str) -> None:
        Path(tmp).write_text(new, encoding="utf-8")
        os.chmod(tmp, mode)  # a doc stays readable (atomic_write's temporary file is 600)

    atomic_write(path, write)


def read_block(path: str | os.PathLike[str], name: str) -> str:
    """The body of block ``name`` of ``path`` (markers excluded, stamp line included)."""
    text = Path(path).read_text(encoding="utf-8")
    span = _span(text, name)
    if span is None:
        raise DocBlockError(f"{path}: no generated block {name}")
    begin, end = markers(name)
    return text[span[0] + len(begin): span[1] - len(end)].strip("\n")


def parse_table(body: str) -> list[dict[str, str]]:
    """The rows of the first Markdown table in ``body``, each a dict from header to cell
    (cells stripped; a header repeated is suffixed ``#2``, ``#3``...)."""
    lines = [ln.strip() for ln in body.splitlines()]
    start = next((i for i, ln in enumerate(lines) if ln.startswith("|")), None)
    if start is None or start + 1 >= len(lines) or not set(lines[start + 1]) <= set("|-: "):
        raise DocBlockError("no Markdown table")

    def cells(line: str) -> list[str]:
        return [c.strip() for c in line.strip().strip("|").split("|")]

    heads, seen = [], {}
    for h in cells(lines[start]):
        seen[h] = seen.get(h, 0) + 1
        heads.append(h if seen[h] == 1 else f"{h}#{seen[h]}")
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        row = cells(line)
        if len(row) != len(heads):
            raise DocBlockError(f"table row of {len(row)} cells under {len(heads)} headers")
        rows.append(dict(zip(heads, row, strict=True)))
    return rows
