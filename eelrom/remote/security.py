"""Who may drive the robot: ZeroMQ CURVE keys for the controller and its plants.

CURVE (elliptic-curve encryption and authentication, built into libzmq and pyzmq) encrypts
every message, and the controller answers only plants whose public key it holds. A key
folder made by :func:`make_keys` holds one key pair for the server (``server.key``,
``server.key_secret``) and one for a plant (``client.key``, ``client.key_secret``), in
pyzmq's certificate format (``zmq.auth.load_certificate`` reads them). The server needs
its secret key and the plants' public keys; a plant needs its own key pair and the server's
public key. A plain-text endpoint is allowed on this machine only (127.0.0.0/8, ``::1``,
``ipc://``, ``inproc://``), unless the user says ``insecure``.
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass
from pathlib import Path

from ..errors import InvalidArgument

SERVER, CLIENT = "server", "client"


@dataclass(frozen=True)
class CurveKeys:
    """The keys one side of a connection needs (each a 40-character Z85 ``bytes``).

    Attributes
    ----------
    public, secret : this side's key pair
    server_public : the server's public key (a plant's side; None on the server's)
    clients : folder of the public keys of the plants the server accepts (the server's side)
    """

    public: bytes
    secret: bytes
    server_public: bytes | None = None
    clients: Path | None = None


def make_keys(folder: Path) -> list[Path]:
    """Write a new server key pair and a new plant key pair into ``folder`` (made if missing).

    Existing keys are never written over.

    Returns
    -------
    list of Path
        The four files written.

    Raises
    ------
    InvalidArgument
        When ``folder`` already holds keys of either name.
    """
    import zmq.auth

    folder = Path(folder)
    names = [folder / f"{who}.{ext}" for who in (SERVER, CLIENT) for ext in ("key", "key_secret")]
    existing = [p.name for p in names if p.exists()]
    if existing:
        raise InvalidArgument(f"{folder} already holds {', '.join(existing)}: name an empty folder for new keys")
    folder.mkdir(parents=True, exist_ok=True)
    for who in (SERVER, CLIENT):
        zmq.auth.create_certificates(str(folder), who)
    return names


def _certificate(path: Path, secret: bool) -> tuple[bytes, bytes | None]:
    import zmq.auth

    if not path.is_file():
        raise InvalidArgument(f"{path} does not exist: `eelrom serve --keygen {path.parent}` makes the keys")
    try:
        public, secret_key = zmq.auth.load_certificate(str(path))
    except (ValueError, OSError) as exc:
        raise InvalidArgument(f"{path} is not a ZeroMQ certificate: {exc}") from None
    if secret and not secret_key:
        raise InvalidArgument(f"{path} holds no secret key")
    return public, secret_key


def server_keys(folder: Path) -> CurveKeys:
    """The server's side of a key folder: its key pair and the folder of accepted plants' keys.

    Returns
    -------
    CurveKeys
    """
    folder = Path(folder)
    public, secret = _certificate(folder / f"{SERVER}.key_secret", True)
    return CurveKeys(public, secret, clients=folder)


def client_keys(folder: Path) -> CurveKeys:
    """A plant's side of a key folder: its key pair and the server's public key.

    Returns
    -------
    CurveKeys
    """
    folder = Path(folder)
    public, secret = _certificate(folder / f"{CLIENT}.key_secret", True)
    server_public, _ = _certificate(folder / f"{SERVER}.key", False)
    return CurveKeys(public, secret, server_public=server_public)


def is_local(endpoint: str) -> bool:
    """Whether ``endpoint`` can be reached from this machine only.

    Returns
    -------
    bool

    Examples
    --------
    >>> is_local("tcp://127.0.0.1:5555"), is_local("tcp://[::1]:5555"), is_local("tcp://0.0.0.0:5555")
    (True, True, False)
    >>> is_local("tcp://localhost:5555"), is_local("ipc:///tmp/eelrom"), is_local("tcp://*:5555")
    (True, True, False)
    """
    scheme, _, rest = endpoint.partition("://")
    if scheme in ("ipc", "inproc"):
        return True
    host = rest.rsplit(":", 1)[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_endpoint(endpoint: str, keys: CurveKeys | None, insecure: bool) -> None:
    """Refuse a plain-text endpoint that other machines can reach, unless ``insecure``.

    Raises
    ------
    InvalidArgument
        One sentence naming the endpoint and the two ways on.
    """
    if keys is None and not insecure and not is_local(endpoint):
        raise InvalidArgument(f"{endpoint} can be reached from other machines, and without keys anyone there "
                              "could read the token and drive the robot: give --keys DIR (made by "
                              "`eelrom serve --keygen DIR`), or --insecure on a network you trust")


class KeyCheck:
    """libzmq's authentication requests (ZAP) for a CURVE server's context, answered in the server's
    own loop: a plant whose public key is in the key folder is admitted, any other refused.

    Parameters
    ----------
    context : the zmq.Context of the server socket
    clients : folder whose ``*.key`` files are the admitted plants' public keys
    """

    ENDPOINT = "inproc://zeromq.zap.01"  # the ZAP endpoint of RFC 27, one per context

    def __init__(self, context, clients: Path):
        import zmq
        import zmq.auth

        self.admitted = set(zmq.auth.load_certificates(str(clients)))
        self.socket = context.socket(zmq.REP)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.bind(self.ENDPOINT)
        self.refused = 0

    def handle(self) -> bool:
        """Answer one request waiting on :attr:`socket`.

        Returns
        -------
        bool
            Whether the plant was admitted.
        """
        from zmq.utils import z85

        version, request_id, _domain, _address, _identity, mechanism, *credentials = self.socket.recv_multipart()
        ok = mechanism == b"CURVE" and len(credentials) == 1 and z85.encode(credentials[0]) in self.admitted
        self.refused += not ok
        self.socket.send_multipart([version, request_id, b"200" if ok else b"400",
                                    b"OK" if ok else b"unknown plant key", b"", b""])
        return ok

    def close(self) -> None:
        """Close the socket."""
        self.socket.close()


def secure_server(sock, keys: CurveKeys) -> KeyCheck:
    """Make ``sock`` a CURVE server that admits only the plants whose public keys are in
    ``keys.clients``; the returned :class:`KeyCheck` must be answered while the socket serves.

    Returns
    -------
    KeyCheck
    """
    check = KeyCheck(sock.context, keys.clients)
    sock.curve_secretkey, sock.curve_publickey, sock.curve_server = keys.secret, keys.public, True
    return check


def secure_client(sock, keys: CurveKeys) -> None:
    """Make ``sock`` a CURVE client of the server whose public key ``keys`` holds."""
    sock.curve_secretkey, sock.curve_publickey, sock.curve_serverkey = keys.secret, keys.public, keys.server_public
