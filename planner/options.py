"""Argument types and the progress bar shared by the ``flock-planner`` subcommands
(:mod:`planner.cli`, :mod:`planner.pipeline_cli`). Each type raises
``argparse.ArgumentTypeError`` with what it expected; nothing here exits."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

__all__ = ["positive_float", "whole_at_least", "positive_int", "non_negative_int", "out_file",
           "out_report", "weight", "progress"]


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return value


def whole_at_least(low: int):
    """An argparse type: a whole number >= ``low``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {low}, got {text!r}")
        return value

    return parse


positive_int = whole_at_least(1)
non_negative_int = whole_at_least(0)


def out_file(text: str) -> str:
    """An output file path: not a directory, in a directory that exists."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"expected a file to write, {text!r} is a directory")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise argparse.ArgumentTypeError(f"expected a file in an existing directory, got "
                                         f"{text!r}")
    return text


def out_report(text: str) -> str:
    """A report path: not a directory (missing parent directories are created)."""
    if Path(text).is_dir():
        raise argparse.ArgumentTypeError(f"expected a file to write, {text!r} is a directory")
    return text


def weight(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and 0 <= value <= 10):
        raise argparse.ArgumentTypeError(f"expected a number in [0, 10], got {text!r}")
    return value


def progress(label: str, quiet: bool):
    """A rich progress bar as a (done, total) callback, or None when quiet."""
    if quiet:
        return None, None
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    bar = Progress(TextColumn(label), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                   TimeRemainingColumn(), transient=True)
    task = bar.add_task(label, total=None)

    def update(done: int, total: int) -> None:
        bar.update(task, completed=done, total=total)

    return bar, update
