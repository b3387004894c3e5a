"""Credentials of ``uvc serve``: a file that is not world-readable, checked on every request.

The credentials file is TOML with a bearer token, an HTTP basic user and password (what
Open-RMF's fleet adapter configuration carries: ``robot_config.user`` / ``password``),
or both::

    token = "a long random string"
    user = "rmf"
    password = "another long random string"

The file must be a regular file that others (neither owner nor group) can read, write
or execute: ``uvc serve`` and ``uvc site check`` refuse it otherwise, with one line
(exit 3). Git does not keep a file's read bits, so no credentials file is committed:
make one with ``install -m 600 /dev/null credentials.toml`` and edit it.

:class:`AuthMiddleware` is a plain ASGI middleware in front of the whole application,
so every path (Open-RMF's, ``/uvc/v1``, the OpenAPI document and its pages, and paths
that do not exist) needs the credentials: a request without them, or with wrong ones,
gets 401 (with ``WWW-Authenticate``) and a warning in the log naming the client, the
method, the path and why, never the credentials it sent. Comparisons are constant-time.
"""

from __future__ import annotations

import base64
import binascii
import hmac
import json
import logging
import stat
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mission.errors import ConfigError

log = logging.getLogger("uvc.auth")

#: Permission bits the credentials file must not have: any access by others.
FORBIDDEN_MODE = stat.S_IRWXO
_KEYS = ("token", "user", "password")


@dataclass(frozen=True)
class Credentials:
    token: str | None = None
    user: str | None = None
    password: str | None = None

    def describe(self) -> str:
        kinds = [k for k, v in (("bearer token", self.token), ("basic user and password", self.user)) if v]
        return " and ".join(kinds)

    def check(self, authorization: str | None) -> str | None:
        """None when ``authorization`` (the header's value) holds valid credentials, else why not."""
        if not authorization:
            return "no credentials"
        scheme, _, value = authorization.strip().partition(" ")
        scheme = scheme.lower()
        value = value.strip()
        if scheme == "bearer":
            if self.token is None:
                return "bearer tokens are not accepted (no token configured)"
            ok = hmac.compare_digest(value.encode(), self.token.encode())
            return None if ok else "wrong bearer token"
        if scheme == "basic":
            if self.user is None or self.password is None:
                return "basic credentials are not accepted (no user configured)"
            try:
                decoded = base64.b64decode(value, validate=True).decode("utf-8")
            except (binascii.Error, UnicodeDecodeError):
                return "malformed basic credentials"
            user, sep, password = decoded.partition(":")
            if not sep:
                return "malformed basic credentials"
            # both compared, whatever the first gives (no timing difference between them)
            ok_user = hmac.compare_digest(user.encode(), self.user.encode())
            ok_password = hmac.compare_digest(password.encode(), self.password.encode())
            return None if ok_user and ok_password else "wrong user or password"
        return f"unsupported authorization scheme {scheme!r}"


def load_credentials(path: Path) -> Credentials:
    """The credentials in ``path``; :class:`ConfigError` (one line) if the file is missing,
    readable by others, or holds no usable credentials."""
    try:
        st = path.stat()
    except FileNotFoundError:
        raise ConfigError("no such file (the credentials file; see `uvc serve --help`)", file=path) from None
    except OSError as err:
        raise ConfigError(f"cannot read: {err}", file=path) from err
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError("not a regular file (the credentials file)", file=path)
    if st.st_mode & FORBIDDEN_MODE:
        raise ConfigError(
            f"the credentials file is accessible by others (mode {stat.S_IMODE(st.st_mode):04o});"
            f" make it private: chmod 600 {path}", file=path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        # the error's text may quote the file's content: a secret, never echoed
        raise ConfigError(f"not a readable TOML credentials file ({type(err).__name__})", file=path) from None
    unknown = sorted(set(doc) - set(_KEYS))
    if unknown:
        raise ConfigError("unknown key (expected token, user, password)", file=path, field=unknown[0])
    for key in _KEYS:
        value = doc.get(key)
        if value is not None and (not isinstance(value, str) or not value.strip()):
            raise ConfigError("must be a non-empty string", file=path, field=key)
    creds = Credentials(token=doc.get("token"), user=doc.get("user"), password=doc.get("password"))
    if (creds.user is None) != (creds.password is None):
        raise ConfigError("user and password go together", file=path,
                          field="password" if creds.password is None else "user")
    if creds.token is None and creds.user is None:
        raise ConfigError("no credentials: set token, or user and password", file=path)
    return creds


class AuthMiddleware:
    """ASGI middleware: every HTTP request needs the credentials (see the module docstring)."""

    def __init__(self, app: Any, credentials: Credentials) -> None:
        self.app = app
        self.credentials = credentials

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] not in ("http", "websocket"):  # lifespan
            await self.app(scope, receive, send)
            return
        header = None
        for name, value in scope.get("headers", ()):
            if name == b"authorization":
                header = value.decode("latin-1")
                break
        why = self.credentials.check(header)
        if why is None:
            await self.app(scope, receive, send)
            return
        client = scope.get("client") or ("?", 0)
        log.warning("401 %s %s from %s: %s", scope.get("method", "WEBSOCKET"), scope.get("path"), client[0], why)
        if scope["type"] == "websocket":  # no websocket routes; refused all the same
            await send({"type": "websocket.close", "code": 1008})
            return
        body = json.dumps({"success": False, "msg": "unauthorized", "detail": "unauthorized"}).encode()
        await send({"type": "http.response.start", "status": 401, "headers": [
            (b"content-type", b"application/json"),
            (b"content-length", str(len(body)).encode()),
            (b"www-authenticate", b'Bearer realm="uvc", Basic realm="uvc"'),
        ]})
        await send({"type": "http.response.body", "body": body})
