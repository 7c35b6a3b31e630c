"""
Who may talk to the car studio, as Jupyter decides it for a local web tool: a
request must name the studio's own address in ``Host`` (a rebound DNS name does not), carry the
run's secret token, and, when it changes anything, come from the studio's own page (``Origin``).
"""

import hmac
import ipaddress
import secrets
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler
from urllib.parse import parse_qs, urlsplit

TOKEN_HEADER = "X-Studio-Token"
LOOPBACK_NAMES: frozenset[str] = frozenset({"127.0.0.1", "localhost", "::1"})


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a name or an address) is this machine only."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def is_wildcard(host: str) -> bool:
    """Whether binding ``host`` listens on every address of the machine (``0.0.0.0``, ``::``)."""
    try:
        return ipaddress.ip_address(host).is_unspecified
    except ValueError:
        return False


@dataclass(frozen=True)
class Access:
    """
    The rules for one run of the studio.

    :param host: the address the servers bound; requests may name it or ``localhost``/``127.0.0.1``
        in ``Host`` (any name when it is a wildcard address such as ``0.0.0.0``: the token still holds)
    :param token: the secret every API request carries (a new random one by default)
    """

    host: str = "127.0.0.1"
    token: str = field(default_factory=lambda: secrets.token_urlsafe(24))

    def refusal(self, handler: BaseHTTPRequestHandler, port: int, changes_state: bool, needs_token: bool) -> str | None:
        """
        :param handler: the request
        :param port: the port it came in on
        :param changes_state: a request that changes something (its ``Origin`` must be the page's)
        :param needs_token: a request that must carry the token (all but the page's own files)
        :return: why the request is refused, or None to serve it
        """
        host_header = handler.headers.get("Host", "")
        name, got_port = _split_host(host_header)
        allowed = LOOPBACK_NAMES | {self.host.lower()}
        if got_port != port or not (is_wildcard(self.host) or name in allowed):
            return "the request's Host is not this studio's address"
        origin = handler.headers.get("Origin")
        if changes_state:
            if origin is not None and origin != f"http://{host_header}":
                return "the request comes from another site"
            if handler.headers.get("Sec-Fetch-Site", "same-origin") not in ("same-origin", "none"):
                return "the request comes from another site"
        if needs_token and not hmac.compare_digest(self._token_of(handler).encode(), self.token.encode()):
            return "the request lacks the studio's token: open the address the command printed"
        return None

    @staticmethod
    def _token_of(handler: BaseHTTPRequestHandler) -> str:
        given = handler.headers.get(TOKEN_HEADER)
        if given is None:
            given = (parse_qs(urlsplit(handler.path).query).get("token") or [""])[0]
        return given


def _split_host(header: str) -> tuple[str, int | None]:
    """``Host: name:port`` (``[::1]:port`` for IPv6) as (lower-case name, port or None)."""
    header = header.strip().lower()
    if header.startswith("["):
        name, _, rest = header[1:].partition("]")
        port = rest[1:] if rest.startswith(":") else ""
    else:
        name, _, port = header.rpartition(":") if ":" in header else (header, "", "")
    return name, int(port) if port.isascii() and port.isdigit() else None
