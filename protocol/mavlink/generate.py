"""Regenerates ``protocol/mavlink/ofnav.py`` from ``ofnav.xml`` with pymavlink's own generator.

The dialect includes ``common.xml``; the included definitions are taken from the pymavlink release the
project pins (they ship beside its generated dialects), so the checked-in module, the XML and the
generator version agree. ``tests/test_mavlink_dialect.py`` fails when the checked-in module is stale.

Usage: ``python -m protocol.mavlink.generate`` (writes the module) or ``--check`` (exit 1 when stale).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

import pymavlink
from pymavlink.generator import mavgen

HERE = Path(__file__).resolve().parent
DIALECT_XML = HERE / "ofnav.xml"
GENERATED_MODULE = HERE / "ofnav.py"
#: The definitions ofnav.xml includes, directly or through one another.
INCLUDED_XML = ("development.xml", "common.xml", "standard.xml", "minimal.xml")


def pymavlink_definitions_dir() -> Path:
    """Where the installed pymavlink keeps the MAVLink 2 definitions it was generated from."""
    return Path(pymavlink.__file__).resolve().parent / "dialects" / "v20"


def generate_source() -> str:
    """The Python source pymavlink's generator produces for ``ofnav.xml`` (MAVLink 2 wire protocol)."""
    with tempfile.TemporaryDirectory() as tmp:
        tmp_dir = Path(tmp)
        for name in INCLUDED_XML:
            shutil.copy(pymavlink_definitions_dir() / name, tmp_dir / name)
        shutil.copy(DIALECT_XML, tmp_dir / DIALECT_XML.name)
        out = tmp_dir / "ofnav.py"
        opts = mavgen.Opts(str(out), wire_protocol="2.0", language="Python3", validate=True)
        if not mavgen.mavgen(opts, [str(tmp_dir / DIALECT_XML.name)]):
            raise RuntimeError(f"mavgen failed on {DIALECT_XML}")
        return out.read_text()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only check that the module is up to date")
    args = parser.parse_args(argv)
    source = generate_source()
    if args.check:
        current = GENERATED_MODULE.read_text() if GENERATED_MODULE.exists() else ""
        if current != source:
            print(f"{GENERATED_MODULE} is out of date with {DIALECT_XML}")
            print("run: python -m protocol.mavlink.generate")
            return 1
        print(f"{GENERATED_MODULE} is up to date")
        return 0
    GENERATED_MODULE.write_text(source)
    print(f"wrote {GENERATED_MODULE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
