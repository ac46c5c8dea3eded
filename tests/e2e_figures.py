"""The figures the end-to-end tests measure, appended to ``out/e2e/figures.jsonl`` for the record."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

from protocol.runtime.json_dataclass import to_json

FIGURES = Path(__file__).resolve().parent.parent / "out" / "e2e" / "figures.jsonl"


def _plain(value: Any) -> Any:
    return to_json(value) if dataclasses.is_dataclass(value) else str(value)


def record(name: str, **figures: Any) -> None:
    FIGURES.parent.mkdir(parents=True, exist_ok=True)
    with FIGURES.open("a") as out:
        out.write(json.dumps({"test": name, "time": time.time(), **figures}, default=_plain) + "\n")
    print(f"{name}: {json.dumps(figures, default=_plain)}")
