"""The plant's side of the protocol: a REQ socket that survives a restarted or silent controller.

A request that gets no reply within ``timeout`` seconds closes the socket and opens a new one
(ZeroMQ's "lazy pirate" pattern), so the next request reaches a restarted server; the caller
decides what the plant does meanwhile (the real-time plant holds the safe input).
"""

from __future__ import annotations

import time

from ..errors import EelromError, InvalidArgument
from .protocol import decode, encode
from .security import CurveKeys, secure_client


class NoReply(EelromError):
    """The controller did not answer within the timeout."""


class Client:
    """Talks to ``eelrom serve``.

    Parameters
    ----------
    endpoint : e.g. ``tcp://127.0.0.1:5555``
    token : the server's shared token, if it requires one
    timeout : seconds to wait for each reply
    keys : the plant's CURVE keys and the server's public key (:func:`~eelrom.remote.security.client_keys`),
        for a server started with keys

    Examples
    --------
    >>> client = Client("tcp://127.0.0.1:5555", timeout=0.05)
    >>> try:
    ...     client.hello()
    ... except NoReply as exc:  # nobody serves there
    ...     print(exc)
    no reply from tcp://127.0.0.1:5555 within 0.05 s
    >>> client.close()
    """

    def __init__(self, endpoint: str, token: str | None = None, timeout: float = 1.0, keys: CurveKeys | None = None):
        import zmq

        self.endpoint, self.token, self.timeout, self.keys = endpoint, token, float(timeout), keys
        self._zmq, self._ctx = zmq, zmq.Context.instance()
        self._sock = None
        self._connect()

    def _connect(self) -> None:
        zmq = self._zmq
        if self._sock is not None:
            self._sock.close()
        self._sock = self._ctx.socket(zmq.REQ)
        self._sock.setsockopt(zmq.LINGER, 0)
        if self.keys is not None:
            secure_client(self._sock, self.keys)
        try:
            self._sock.connect(self.endpoint)
        except zmq.ZMQError as exc:
            self._sock.close()
            raise InvalidArgument(f"cannot connect to {self.endpoint}: {exc}") from None

    def request(self, message: dict) -> dict:
        """Send one request and wait for its reply; reconnect if none comes.

        Returns
        -------
        dict
            The reply (``hello``, ``input``, ``reset`` or ``error``).

        Raises
        ------
        NoReply
            When no reply came within ``timeout``; the socket is renewed for the next request.
        """
        if self.token is not None:
            message = {**message, "token": self.token}
        self._sock.send(encode(message))
        if self._sock.poll(int(1e3 * self.timeout), self._zmq.POLLIN):
            return decode(self._sock.recv())
        self._connect()
        raise NoReply(f"no reply from {self.endpoint} within {self.timeout:g} s")

    def hello(self) -> dict:
        """Announce the plant (the controller restarts at step 0).

        The reply gives the controller's ``p``, ``m``, ``dt`` and ``horizon``.

        Returns
        -------
        dict
        """
        return self.request({"type": "hello"})

    def measure(self, y, t: float, seq: int) -> dict:
        """Send the outputs ``y`` (p,) measured at time ``t`` (s); the reply holds the input ``u``.

        Returns
        -------
        dict
        """
        return self.request({"type": "measure", "seq": int(seq), "t": float(t), "y": [float(v) for v in y]})

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()


def wait_for_server(client: Client, seconds: float) -> dict:
    """Say hello until the server answers or ``seconds`` pass.

    Returns
    -------
    dict
        The server's hello.

    Raises
    ------
    NoReply
        When nothing answered in time.
    """
    end = time.monotonic() + seconds
    while True:
        try:
            return client.hello()
        except NoReply:
            if time.monotonic() > end:
                raise NoReply(f"no controller answered at {client.endpoint} within {seconds:g} s") from None
