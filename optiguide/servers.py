"""The servers the project starts and the network (README: "Servers and the network"):
every one listens on the loopback address unless the user asks otherwise, because Meshcat
has no authentication and the console's page drives the arm."""

from __future__ import annotations

# Every server the project starts listens here unless a --host says otherwise: Meshcat
# has no authentication, and the console's page drives the arm (README: "Servers and
# the network").
LOOPBACK_HOST = "localhost"
# The host values that mean "every interface" (Drake's Meshcat takes "*" and "" too).
_ALL_INTERFACES = frozenset({"", "*", "0.0.0.0", "::"})


def _bare_host(host: str) -> str:
    return host[1:-1] if host.startswith("[") and host.endswith("]") else host


def is_loopback(host: str | None) -> bool:
    """Whether a server bound to ``host`` (a name or an address; None: the default,
    :data:`LOOPBACK_HOST`) is reachable from this machine only: ``localhost``, an
    address in 127.0.0.0/8 or ``::1``, or a name all of whose addresses are."""
    import ipaddress
    import socket

    if host is None:
        return True
    name = _bare_host(host.strip())
    if name.lower() == "localhost":
        return True
    if name in _ALL_INTERFACES:
        return False
    try:
        return ipaddress.ip_address(name.split("%")[0]).is_loopback
    except ValueError:
        pass
    try:
        addresses = {info[4][0] for info in socket.getaddrinfo(name, None)}
    except OSError:
        return False  # unknown names are not taken for loopback
    return bool(addresses) and all(ipaddress.ip_address(a.split("%")[0]).is_loopback for a in addresses)


def make_meshcat(host: str | None = None, port: int | None = None):
    """The project's one way to start a Meshcat server (the CLI, the console, the
    preview). It listens on :data:`LOOPBACK_HOST` unless ``host`` is given (``0.0.0.0``:
    every interface), on ``port`` or the first free one from 7000; its ``web_url()`` is
    the one a browser on this machine opens (``http://localhost:7000`` also when it
    listens on every interface, whereas Drake's default prints ``http://*:7000`` or
    ``http://0.0.0.0:7000``; IPv6 addresses in brackets)."""
    from pydrake.geometry import Meshcat, MeshcatParams

    host = LOOPBACK_HOST if host is None else _bare_host(host.strip())
    params = MeshcatParams(host=host)
    if port is not None:
        params.port = port
    if host in _ALL_INTERFACES:
        params.web_url_pattern = "http://localhost:{port}"
    elif ":" in host:  # an IPv6 address
        params.web_url_pattern = "http://[{host}]:{port}"
    return Meshcat(params)
