"""What the before-and-after benches share: a checkout of the baseline revision, and their JSON output.

A bench measured "side by side" runs the same thing in a checkout of the code before a change (a git
revision, checked out once as a detached worktree under ``out/bench/``) and in this tree, in one run.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent


def checkout(revision: str, under: Path) -> Path:
    """A checkout of ``revision`` in ``under/baseline-<revision>`` (made once, then reused)."""
    tree = under.resolve() / f"baseline-{revision}"
    if not (tree / "ofnav").is_dir():
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), revision], check=True
        )
    return tree


def environment_of(tree: Path) -> dict[str, str]:
    """The environment in which a Python process imports the code of ``tree``."""
    return dict(os.environ, PYTHONPATH=str(tree))


def write_json(path: Path, data: dict[str, Any]) -> None:
    """The bench's figures into ``path`` (its folder made), and a line saying so."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2) + "\n")
    print(f"wrote {path}")
