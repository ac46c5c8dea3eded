"""Where the parameters a user set are kept across restarts.

The real-time flight software keeps them in a file beside the configuration
(``onboard.parameters_file``), one ``NAME VALUE`` line per parameter that differs from its default, with
``#`` comments: the format MAVProxy's ``param load`` and ``param save`` use, so a file can be edited by
hand or carried between tools. A lockstep run keeps them in memory (:class:`MemoryStore`): it starts
from the code's defaults every time.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Protocol


class StoreError(Exception):
    """The parameters could not be read or written; the message says which file and why."""


class ParameterStore(Protocol):
    """Keeps the parameters that differ from their defaults."""

    def load(self) -> dict[str, float]:
        """The values kept, by name ({} when there are none)."""
        ...

    def save(self, values: Mapping[str, float]) -> None:
        """Keep ``values`` (all of them: the ones not in it are back at their defaults)."""
        ...


class MemoryStore:
    """Keeps the values in memory (lockstep runs and tests)."""

    def __init__(self, values: Mapping[str, float] | None = None) -> None:
        self.values: dict[str, float] = dict(values or {})
        self.saves = 0

    def load(self) -> dict[str, float]:
        return dict(self.values)

    def save(self, values: Mapping[str, float]) -> None:
        self.values = dict(values)
        self.saves += 1


def parse_parameters(text: str, source: str) -> dict[str, float]:
    """The ``NAME VALUE`` lines of ``text`` (``source`` names it in errors).

    Raises:
        StoreError: naming the line of one that is neither a comment, blank, nor a name and a number.
    """
    values: dict[str, float] = {}
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").split()
        if len(parts) != 2:
            raise StoreError(f"{source}:{number}: expected 'NAME VALUE', got {raw.strip()!r}")
        name, text_value = parts
        try:
            value = float(text_value)
        except ValueError:
            raise StoreError(f"{source}:{number}: {name}: {text_value!r} is not a number") from None
        if not math.isfinite(value):
            raise StoreError(f"{source}:{number}: {name}: {text_value!r} is not a finite number")
        values[name] = value
    return values


def format_parameters(values: Mapping[str, float]) -> str:
    """``values`` as ``NAME VALUE`` lines, by name, with a header saying what the file is."""
    lines = [
        "# ofnav onboard parameters: the values set over MAVLink that differ from the defaults.",
        "# One 'NAME VALUE' per line (MAVProxy's param file format); written by the flight software.",
    ]
    lines += [f"{name} {value!r}" for name, value in sorted(values.items())]
    return "\n".join(lines) + "\n"


class ParameterFile:
    """The parameters in a ``NAME VALUE`` file.

    Args:
        path: the file; it need not exist (no values yet), its folder must for a save.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)

    def load(self) -> dict[str, float]:
        try:
            text = self.path.read_text()
        except FileNotFoundError:
            return {}
        except OSError as error:
            raise StoreError(f"cannot read {self.path}: {error.strerror}") from None
        return parse_parameters(text, str(self.path))

    def save(self, values: Mapping[str, float]) -> None:
        """Write ``values`` whole, or not at all (a temporary file renamed over the old one)."""
        try:
            descriptor, temporary = tempfile.mkstemp(prefix=".parameters-", dir=self.path.parent)
        except OSError as error:
            raise StoreError(f"cannot write beside {self.path}: {error.strerror}") from None
        try:
            with os.fdopen(descriptor, "w") as handle:
                handle.write(format_parameters(values))
            os.replace(temporary, self.path)
        except OSError as error:
            Path(temporary).unlink(missing_ok=True)
            raise StoreError(f"cannot write {self.path}: {error.strerror}") from None
