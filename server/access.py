"""Who may use the app: the access token, the session cookie that carries it for browsers, the
allowed Origins of websockets, and the redaction of the token from logs.

Token mode (a token configured; mandatory beyond localhost): an API request authenticates with
``Authorization: Bearer <token>`` (scripts) or the session cookie (pages). A page is opened once
with the token in its fragment (``/#token=...``, never sent to the server) or query; it exchanges
the token for the cookie (``POST /api/session`` with the Bearer header) and drops it from the
address bar. The cookie is HttpOnly (no script reads it), SameSite=Strict (no other site's page
sends it) and holds a value derived from the token (an HMAC), not the token itself: it stays valid
across restarts with the same token and is void when the token changes. Query-string tokens are
not accepted by the API: URLs end up in logs, histories and Referer headers.

No token: only clients on this machine are answered (whatever the bound address), and only
under a loopback Host name, so a foreign site whose DNS name is rebound to 127.0.0.1 cannot use the
API from the labeller's browser.

``check_access`` is the one check; ``server.deps.require_access`` (API routers) and the viser
proxy (``server.viewer.proxy``) map its errors to HTTP / websocket refusals.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import re
from urllib.parse import urlsplit

from server.settings import Settings, is_loopback

SESSION_COOKIE = "knotlab_session"
REDACTED = "[redacted]"


class AccessError(Exception):
    """The request may not proceed; ``message`` says how to get in."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class Unauthenticated(AccessError):
    """Token mode, and no valid token or session cookie came with the request."""


class Forbidden(AccessError):
    """Refused whatever credentials came (a remote client of a token-less server, a foreign Origin)."""


def session_value(token: str) -> str:
    """The session cookie's value for ``token``: an HMAC of it, so the cookie is not the token."""
    return hmac.new(token.encode(), b"knotlab-session-v1", hashlib.sha256).hexdigest()


def host_name(host_header: str) -> str:
    """The name in a Host header, without its port (``[::1]:8000`` -> ``::1``); "" if malformed."""
    try:
        return urlsplit(f"//{host_header}").hostname or ""
    except ValueError:  # e.g. an unclosed IPv6 bracket
        return ""


def check_access(settings: Settings, *, client_host: str | None, host_header: str | None, bearer: str | None,
                 cookie: str | None) -> None:
    """Raise ``Unauthenticated`` / ``Forbidden`` unless the request may use the app."""
    if settings.token is None:
        if client_host is None or not is_loopback(client_host):
            raise Forbidden("this server has no access token configured and only answers requests from this machine")
        if not host_header or not is_loopback(host_name(host_header)):
            raise Forbidden(f"this server has no access token configured and only answers requests addressed to "
                            f"a loopback name (localhost, 127.0.0.1), not {host_header!r}")
        return
    if bearer:
        if hmac.compare_digest(bearer.encode(), settings.token.encode()):
            return
        raise Unauthenticated("invalid access token")
    if cookie:
        if hmac.compare_digest(cookie.encode(), session_value(settings.token).encode()):
            return
        raise Unauthenticated("the session has expired (the server's token changed): open the page with its "
                              "new token, e.g. http://<host>:<port>/#token=<token>")
    raise Unauthenticated("an access token is required: send 'Authorization: Bearer <token>', or open the page as "
                          "http://<host>:<port>/#token=<token> (the address `knotlab serve` printed)")


def origin_allowed(settings: Settings, origin: str | None, host: str | None) -> bool:
    """Whether a websocket opened by a page of ``origin`` may reach the app at ``host`` (its Host
    header): only the app's own pages (same scheme-less host and port). Without a token the page must
    also be on a loopback name, so a foreign site rebinding its DNS name to 127.0.0.1 is refused."""
    if not origin or not host:
        return False
    parts = urlsplit(origin)
    if parts.scheme not in ("http", "https") or not parts.netloc:
        return False
    if parts.netloc.lower() != host.lower():
        return False
    return settings.token is not None or is_loopback(parts.hostname or "")


# -- logs -----------------------------------------------------------------------------------------

_QUERY_TOKEN = re.compile(r"(?i)((?:[?&#]|%3F|%26)token=)[^&\s\"'#]*")
_BEARER = re.compile(r"(?i)(bearer\s+)[A-Za-z0-9._~+/=\-]+")


class RedactSecrets(logging.Filter):
    """Rewrites a record's message so that no access token is written: the configured token (and its
    session value) wherever it appears, any ``token=`` URL parameter and any ``Bearer`` credential.
    Attached to handlers (they see every record they write, from any logger) and to uvicorn's loggers."""

    def __init__(self, secrets: tuple[str, ...] = ()) -> None:
        super().__init__()
        self.secrets = tuple(s for s in secrets if s)

    def redact(self, text: str) -> str:
        for secret in self.secrets:
            text = text.replace(secret, REDACTED)
        text = _QUERY_TOKEN.sub(lambda m: m.group(1) + REDACTED, text)
        return _BEARER.sub(lambda m: m.group(1) + REDACTED, text)

    def _arg(self, value: object) -> object:
        if isinstance(value, (int, float)) or value is None:
            return value  # keeps %d / %f formats working
        text = str(value)
        redacted = self.redact(text)
        return value if redacted == text else redacted

    def filter(self, record: logging.LogRecord) -> bool:
        # Arguments are redacted one by one (uvicorn's access formatter unpacks them), then the text.
        if isinstance(record.msg, str):
            record.msg = self.redact(record.msg)
        if isinstance(record.args, tuple):
            record.args = tuple(self._arg(arg) for arg in record.args)
        elif isinstance(record.args, dict):
            record.args = {key: self._arg(value) for key, value in record.args.items()}
        if record.exc_info and not record.exc_text:
            record.exc_text = self.redact(logging.Formatter().formatException(record.exc_info))
        return True


LOGGERS_TO_REDACT = ("", "uvicorn", "uvicorn.access", "uvicorn.error", "server", "db")


def install_log_redaction(settings: Settings) -> RedactSecrets:
    """Attach a ``RedactSecrets`` for ``settings.token`` to the loggers uvicorn and the app write to,
    and to their handlers (replacing one installed before, e.g. by an earlier app in this process)."""
    secrets = (settings.token, session_value(settings.token)) if settings.token else ()
    redactor = RedactSecrets(secrets)
    for name in LOGGERS_TO_REDACT:
        logger = logging.getLogger(name)
        for target in (logger, *logger.handlers):
            for old in [f for f in target.filters if isinstance(f, RedactSecrets)]:
                target.removeFilter(old)
            target.addFilter(redactor)
    return redactor
