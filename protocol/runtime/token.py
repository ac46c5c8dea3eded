"""The access token: what the GCS panel and the control links ask for when served beyond loopback.

Made like the radio's signing key (:func:`protocol.runtime.config.write_signing_key`): 32 random bytes
as 64 hex digits in ``access.token_file`` (default ``config/access.token``, beside the radio key,
readable by its owner only, never committed). ``ofnav keygen`` writes it, ``ofnav up`` too when there
is none, and ``ofnav up`` prints the panel's address with it (``http://host:8080/?token=...``).

Who asks for it: a server bound beyond loopback (``ground.gcs_allow_remote``,
``links.<control>.allow_remote``). On loopback nothing does: whoever reaches loopback is on this
machine already. Clients send it whenever the file is there (a server that does not ask ignores it).
Tokens are compared in constant time (:func:`hmac.compare_digest`).
"""

from __future__ import annotations

import hmac
import os
from pathlib import Path

from protocol.runtime.config import (
    CONTROL_LINKS,
    SIGNING_KEY_BYTES,
    ConfigError,
    OfnavConfig,
    endpoint_host_port,
    is_loopback,
    read_secret,
    write_secret,
)

#: As many as the radio's key (``read_secret`` reads either).
ACCESS_TOKEN_BYTES = SIGNING_KEY_BYTES


def create_token(path: Path) -> str:
    """Write a new random token to ``path``, readable by its owner only; returns it."""
    secret = os.urandom(ACCESS_TOKEN_BYTES)
    write_secret(path, secret)
    return secret.hex()


def read_token(path: Path) -> str:
    """The token in ``path`` (as 64 lower-case hex digits); ConfigError naming ``access.token_file``
    and what to do otherwise."""
    return read_secret(path, "access.token_file", "the access token", "`ofnav keygen --token --force`").hex()


def token_matches(given: object, expected: str) -> bool:
    """Whether ``given`` (anything a request carried) is ``expected``, in time independent of where
    they differ."""
    if not isinstance(given, str):
        return False
    return hmac.compare_digest(given.encode("utf-8", "surrogatepass"), expected.encode())


def panel_token(config: OfnavConfig) -> str | None:
    """The token the GCS panel asks for: None on loopback; ConfigError when it is needed but missing."""
    return None if is_loopback(config.ground.gcs_host) else read_token(config.token_path)


def control_token(config: OfnavConfig, link: str) -> str | None:
    """The token control link ``link``'s server asks for: None when it listens on loopback alone;
    ConfigError when it is needed but missing."""
    listen = getattr(config.links, link).listen
    return None if is_loopback(endpoint_host_port(listen)[0]) else read_token(config.token_path)


def client_token(config: OfnavConfig) -> str | None:
    """The token a client sends: the file's, when there is one (a server that does not ask ignores it)."""
    try:
        return read_token(config.token_path)
    except ConfigError:
        return None


def token_needed(config: OfnavConfig) -> bool:
    """Whether anything this configuration serves asks for the token."""
    remote_controls = any(
        not is_loopback(endpoint_host_port(getattr(config.links, link).listen)[0]) for link in CONTROL_LINKS
    )
    return remote_controls or (config.ground.gcs_enabled and not is_loopback(config.ground.gcs_host))
