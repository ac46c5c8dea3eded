"""The dependency rule of docs/architecture.md: ``protocol <- {ground, onboard, sim} <- ofnav``.

- protocol imports none of the other packages;
- ground, onboard and sim import protocol (and third-party libraries), never each other;
- ofnav, the application, may import all of them; nothing imports ofnav.

Every import counts: at the top of a module, inside a function, under ``if TYPE_CHECKING``, and
relative ones, resolved against the module's own package.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("protocol", "sim", "onboard", "ground", "ofnav")
#: What each package may import of the others.
ALLOWED: dict[str, set[str]] = {
    "protocol": set(),
    "ground": {"protocol"},
    "onboard": {"protocol"},
    "sim": {"protocol"},
    "ofnav": {"protocol", "ground", "onboard", "sim"},
}


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(path: Path, root: Path = ROOT) -> set[str]:
    """Every module ``path`` imports (dotted names, relative imports resolved against ``root``)."""
    tree = ast.parse(path.read_text(), str(path))
    package = module_name(path, root).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            module = ".".join([*base, *([node.module] if node.module else [])])
            names.add(module)
    return names


def imported_packages(path: Path, root: Path = ROOT) -> set[str]:
    return {name.split(".")[0] for name in imported_modules(path, root)} & set(PACKAGES)


def modules(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


@pytest.mark.parametrize("package", PACKAGES)
def test_packages_import_only_what_the_rule_allows(package: str) -> None:
    allowed = ALLOWED[package] | {package}
    for path in modules(package):
        forbidden = imported_packages(path) - allowed
        assert not forbidden, f"{path.relative_to(ROOT)} imports {sorted(forbidden)}"


def test_the_walk_sees_every_kind_of_import(tmp_path: Path) -> None:
    # The rule is only as good as the walk: a function-level, a TYPE_CHECKING and a relative import.
    probe = tmp_path / "ground" / "gcs" / "probe.py"
    probe.parent.mkdir(parents=True)
    probe.write_text(
        "from typing import TYPE_CHECKING\n"
        "from ..flow import measure\n"
        "if TYPE_CHECKING:\n    import onboard.node\n"
        "def f():\n    from sim import vehicle\n"
    )
    assert imported_modules(probe, tmp_path) >= {"ground.flow", "onboard.node", "sim"}
    assert imported_packages(probe, tmp_path) == {"ground", "onboard", "sim"}


def test_the_application_is_where_the_nodes_meet() -> None:
    wiring = imported_packages(ROOT / "ofnav/flight.py")
    assert {"ground", "onboard", "sim"} <= wiring


def imports_name(path: Path, name: str) -> bool:
    tree = ast.parse(path.read_text(), str(path))
    return any(
        isinstance(node, ast.ImportFrom) and any(alias.name == name for alias in node.names)
        for node in ast.walk(tree)
    )


def test_the_truth_estimator_is_offered_only_by_the_lockstep_wiring_and_the_test_switch() -> None:
    users = [
        path.relative_to(ROOT).as_posix()
        for package in PACKAGES
        for path in modules(package)
        if imports_name(path, "TruthEstimator")
    ]
    # onboard/testing/truth_feed.py: the real-time onboard's TEST ONLY switch (onboard.test_truth_estimator).
    assert sorted(users) == ["ofnav/flight.py", "onboard/testing/truth_feed.py"]
