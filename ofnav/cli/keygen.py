"""``ofnav keygen``: create the radio's MAVLink signing key.

ofnav keygen [--config FILE] [--force]

Writes 32 random bytes as hex to the configuration's ``radio.key_file`` (default ``config/radio.key``,
readable by its owner only, never committed: ``.gitignore`` has ``/config/*.key``). Both ends of the
radio read the same file; a new key takes effect when the processes restart.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from protocol.runtime.config import SIGNING_KEY_BYTES, ConfigError, load_config, write_signing_key


def create_key(path: Path) -> None:
    """Write a new random signing key to ``path``."""
    write_signing_key(path, os.urandom(SIGNING_KEY_BYTES))


def keygen(config_path: Path | None, force: bool) -> int:
    try:
        config = load_config(config_path)
    except ConfigError as error:
        print(f"ofnav keygen: {error}", file=sys.stderr)
        return 2
    path = config.key_path
    if path.exists() and not force:
        print(
            f"ofnav keygen: {path} exists; --force replaces it (restart every process after)", file=sys.stderr
        )
        return 1
    create_key(path)
    print(f"wrote a new {SIGNING_KEY_BYTES}-byte radio signing key to {path}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``ofnav keygen`` to the ``ofnav`` command."""
    parser = subparsers.add_parser("keygen", help="create the radio signing key in the config folder")
    parser.add_argument("--config", type=Path, help="configuration file (default config/ofnav.toml)")
    parser.add_argument("--force", action="store_true", help="replace an existing key")
    parser.set_defaults(func=lambda args: keygen(args.config, args.force))
