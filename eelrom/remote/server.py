"""``eelrom serve``: a controller answering a plant's measurements with inputs over ZeroMQ.

One REP socket; each request gets one reply, so a plant never waits on a message that will
not come. The server keeps running through every bad request (an ``error`` reply naming the
field). A plant that sends nothing for ``silence`` seconds after its last measurement is
reported silent; its next measurement is answered with the safe input (zero pressure) and
restarts the controller at that measurement's time, since the estimate no longer follows the
robot. A ``hello`` restarts the controller at step 0, so a restarted plant begins afresh,
unless a plant has sent a measurement within ``silence`` seconds: one plant per controller,
and a second plant's ``hello`` is refused. A measurement's ``t`` outside the reference is
refused, naming ``t``. A restarted server is found again by the client's reconnection. With CURVE
keys (:mod:`eelrom.remote.security`) every message is encrypted and only known plants are answered.
"""

from __future__ import annotations

import gc
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..control.controller import Controller
from ..errors import InvalidArgument
from .protocol import VERSION, ProtocolError, check_request, decode, encode
from .security import CurveKeys, KeyCheck, check_endpoint, secure_server


@dataclass
class ServerStats:
    """What a server has answered.

    Attributes
    ----------
    measurements : measurements answered with the controller's input
    safe : measurements answered with the safe input
    errors : requests refused with an error reply
    silences : times the plant fell silent
    step_seconds : controller step time of every answered measurement
    """

    measurements: int = 0
    safe: int = 0
    errors: int = 0
    silences: int = 0
    step_seconds: list = field(default_factory=list)


class ControllerServer:
    """Answers requests for one :class:`Controller` (no sockets: :meth:`handle` maps bytes to bytes).

    Parameters
    ----------
    controller : Controller
    token : shared secret every request must carry (None: no token)
    silence : seconds without a measurement after which the plant counts as silent
    log : where the server reports (one line per event)

    Examples
    --------
    >>> from eelrom.control import MPC, Controller
    >>> from eelrom.rom import LinearROM
    >>> rom = LinearROM([[0.5]], [[1.0]], [[1.0]], [[0.0]], 0.01)
    >>> mpc = MPC(rom, horizon=5, output_weights=1.0, input_weight=0.0, rate_weight=0.0, u_max=1.0,
    ...           antagonistic=False)
    >>> server = ControllerServer(Controller(mpc, np.array([[0.1]]), np.full((1, 10), 0.5)))
    >>> decode(server.handle(b'{"type": "measure", "seq": 0, "t": 0.0, "y": [0.0]}'))["u"]
    [0.5]
    >>> decode(server.handle(b'{"type": "measure", "y": [0.0, 1.0]}'))["field"]
    'y'
    """

    def __init__(self, controller: Controller, token: str | None = None, silence: float = 0.5,
                 log: Callable[[str], None] = lambda s: None):
        if silence <= 0:
            raise InvalidArgument(f"silence must be a positive number of seconds, got {silence}")
        self.controller, self.token, self.silence, self.log = controller, token, float(silence), log
        # one step on the neutral output, undone: the compiled kernels load now, not in the plant's first period
        controller.step(controller.neutral_output)
        controller.reset()
        self.stats = ServerStats()
        self._last_measurement: float | None = None
        self._silent = False

    def hello(self) -> dict:
        """The reply to ``hello``: the protocol version, the controller's sizes and the reference's
        length (``steps``: a measurement's ``t`` may be 0..(steps - 1) dt).

        Returns
        -------
        dict
        """
        c = self.controller
        return {"type": "hello", "version": VERSION, "p": c.rom.p, "m": c.rom.m, "dt": c.dt,
                "horizon": c.mpc.T, "u_max": c.mpc.u_max, "steps": int(c.reference.shape[1])}

    def poll_silence(self, now: float | None = None) -> bool:
        """Report the plant silent once it has sent nothing for ``silence`` seconds.

        Returns
        -------
        bool
            Whether the plant is silent.
        """
        now = time.monotonic() if now is None else now
        if not self._silent and self._last_measurement is not None and now - self._last_measurement > self.silence:
            self._silent = True
            self.stats.silences += 1
            self.log(f"the plant has been silent for {now - self._last_measurement:.2f} s; "
                     "its next measurement gets the safe input (zero pressure)")
        return self._silent

    def handle(self, raw: bytes, now: float | None = None) -> bytes:
        """The reply to one request.

        Returns
        -------
        bytes
            An encoded ``hello``, ``input`` or ``error`` message.
        """
        now = time.monotonic() if now is None else now
        seq = None
        try:
            message = decode(raw)
            seq = message.get("seq") if isinstance(message.get("seq"), int) else None
            req = check_request(message, self.token, self.controller.rom.p)
            if req["type"] == "hello":
                if self._last_measurement is not None and now - self._last_measurement <= self.silence:
                    return self._error(seq, "type", "another plant is being controlled (its last measurement came "
                                       f"{now - self._last_measurement:.3f} s ago): one plant per controller; "
                                       "start another eelrom serve on another endpoint for a second plant")
                self.controller.reset()
                self._last_measurement, self._silent = None, False
                self.log("a plant said hello: the controller starts at step 0")
                return encode(self.hello())
            if req["t"] is not None:
                self.controller.step_of(req["t"])  # a time outside the reference is refused, naming t
            if req["type"] == "reset":
                self._restart(req["t"])
                return encode({"type": "reset", "seq": seq, "k": self.controller.k})
            self.poll_silence(now)
            self._last_measurement = now
            if self._silent:
                self._silent = False
                self._restart(req["t"])
                self.stats.safe += 1
                self.log("the plant is back: safe input sent, the controller restarts")
                return encode({"type": "input", "seq": seq, "k": self.controller.k,
                               "u": self.controller.safe_input.tolist(), "safe": True, "step_ms": 0.0})
            u = self.controller.step(np.asarray(req["y"]), req["t"])
        except ProtocolError as exc:
            return self._error(seq, exc.field, str(exc))
        except InvalidArgument as exc:
            return self._error(seq, "t" if str(exc).startswith("t = ") else "y", str(exc))
        self.stats.measurements += 1
        self.stats.step_seconds.append(self.controller.last_seconds)
        return encode({"type": "input", "seq": seq, "k": self.controller.k - 1, "u": u.tolist(),
                       "safe": False, "step_ms": 1e3 * self.controller.last_seconds})

    def _restart(self, t: float | None) -> None:
        c = self.controller
        c.reset(0 if t is None else int(round(t / c.dt)))

    def _error(self, seq, name: str, message: str) -> bytes:
        self.stats.errors += 1
        self.log(f"refused a request: {name}: {message}")
        return encode({"type": "error", "seq": seq, "field": name, "message": message})


@dataclass
class Listener:
    """A bound REP socket and, with CURVE keys, the :class:`~eelrom.remote.security.KeyCheck` that
    admits the known plants.

    Attributes
    ----------
    socket : zmq.Socket
    keys : KeyCheck or None
    """

    socket: object
    keys: KeyCheck | None = None

    @property
    def endpoint(self) -> str:
        """The address bound (with the port the system chose for ``:*``)."""
        return self.socket.LAST_ENDPOINT.decode()

    def close(self) -> None:
        """Close the sockets (and end a keyed socket's own context)."""
        self.socket.close()
        if self.keys is not None:
            self.keys.close()
            self.socket.context.term()


def bind(endpoint: str = "tcp://127.0.0.1:5555", keys: CurveKeys | None = None, insecure: bool = False) -> Listener:
    """A REP socket bound at ``endpoint``, encrypted and authenticated with ``keys`` when given.

    Returns
    -------
    Listener

    Raises
    ------
    InvalidArgument
        One sentence: a busy or bad endpoint, or one that other machines can reach without keys
        (unless ``insecure``).
    """
    import zmq

    check_endpoint(endpoint, keys, insecure)
    # a keyed socket gets a context of its own: one authenticator per context, none shared between servers
    sock = (zmq.Context.instance() if keys is None else zmq.Context()).socket(zmq.REP)
    sock.setsockopt(zmq.LINGER, 0)
    listener = Listener(sock, None if keys is None else secure_server(sock, keys))
    try:
        sock.bind(endpoint)
    except zmq.ZMQError as exc:
        listener.close()
        raise InvalidArgument(f"cannot listen at {endpoint}: {exc}") from None
    return listener


def serve(server: ControllerServer, endpoint: str | Listener = "tcp://127.0.0.1:5555", *,
          stop: Callable[[], bool] = lambda: False, poll_ms: int = 50) -> None:
    """Answer requests at ``endpoint`` (a loopback address, or a :class:`Listener` from :func:`bind`)
    until ``stop()`` is true (or Ctrl-C).

    Examples
    --------
    >>> import threading  # doctest: +SKIP
    >>> threading.Thread(target=serve, args=(server, "tcp://127.0.0.1:5555"), daemon=True).start()  # doctest: +SKIP
    """
    import zmq

    listener = bind(endpoint) if isinstance(endpoint, str) else endpoint
    sock, keys = listener.socket, listener.keys
    poller = zmq.Poller()
    for s in (sock, None if keys is None else keys.socket):
        if s is not None:
            poller.register(s, zmq.POLLIN)
    gc.freeze()  # the loaded libraries' objects out of the collector's way: no long collection mid-loop
    try:
        while not stop():
            ready = dict(poller.poll(poll_ms))
            if keys is not None and keys.socket in ready and not keys.handle():
                server.log("refused a connection: its key is not in the server's key folder")
            if sock in ready:
                sock.send(server.handle(sock.recv()))
            elif not ready:
                server.poll_silence()
    finally:
        listener.close()
