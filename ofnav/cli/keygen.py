"""``ofnav keygen``: create the radio's MAVLink signing key and the access token.

ofnav keygen [--config FILE] [--force] [--token]

Writes 32 random bytes as hex to the configuration's ``radio.key_file`` (default ``config/radio.key``)
and another 32 to ``access.token_file`` (default ``config/access.token``: what the GCS panel and the
control links ask for when served beyond loopback, :mod:`protocol.runtime.token`), each readable by
its owner only and never committed (``.gitignore`` has ``/config/*.key`` and ``/config/*.token``).
What exists is kept unless ``--force``; ``--token`` makes the access token alone. Both ends of the
radio read the same key file; a new key or token takes effect when the processes restart.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from pathlib import Path

from protocol.runtime.config import SIGNING_KEY_BYTES, ConfigError, load_config, write_signing_key
from protocol.runtime.token import ACCESS_TOKEN_BYTES, create_token


def create_key(path: Path) -> None:
    """Write a new random signing key to ``path``."""
    write_signing_key(path, os.urandom(SIGNING_KEY_BYTES))


def keygen(config_path: Path | None, force: bool, token_only: bool = False) -> int:
    """Write what is missing (everything with ``force``); 1 when everything existed already."""
    try:
        config = load_config(config_path)
    except ConfigError as error:
        print(f"ofnav keygen: {error}", file=sys.stderr)
        return 2
    made: list[tuple[Path, str, Callable[[Path], object]]] = []
    if not token_only:
        made.append((config.key_path, f"{SIGNING_KEY_BYTES}-byte radio signing key", create_key))
    made.append((config.token_path, f"{ACCESS_TOKEN_BYTES}-byte access token", create_token))
    wrote = 0
    for path, what, create in made:
        if path.exists() and not force:
            print(
                f"ofnav keygen: {path} exists; --force replaces it (restart every process after)",
                file=sys.stderr,
            )
            continue
        create(path)
        print(f"wrote a new {what} to {path}")
        wrote += 1
    return 0 if wrote else 1


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``ofnav keygen`` to the ``ofnav`` command."""
    parser = subparsers.add_parser(
        "keygen", help="create the radio signing key and the access token in the config folder"
    )
    parser.add_argument("--config", type=Path, help="configuration file (default config/ofnav.toml)")
    parser.add_argument("--force", action="store_true", help="replace an existing key and token")
    parser.add_argument("--token", action="store_true", help="the access token alone")
    parser.set_defaults(func=lambda args: keygen(args.config, args.force, args.token))
