"""Messages between a plant and ``eelrom serve``: one JSON object per ZeroMQ message, request-reply.

Requests (plant to controller)::

    {"type": "hello", "token": "..."}
    {"type": "measure", "token": "...", "seq": 17, "t": 0.17, "y": [p floats]}
    {"type": "reset", "token": "...", "t": 0.0}

Replies::

    {"type": "hello", "version": 1, "p": 40, "m": 6, "dt": 0.01, "horizon": 499, "u_max": 104.3, "steps": 1001}
    {"type": "input", "seq": 17, "k": 17, "u": [m floats], "safe": false, "step_ms": 0.61}
    {"type": "error", "seq": 17, "field": "y", "message": "..."}

``y`` holds the output points' coordinates as the plant measures them (mm, the robot's output
order), ``u`` the chamber pressures to apply (kPa), ``t`` the plant's clock (s). ``safe`` is
true when the controller sends the safe input (zero pressure) instead of its plan.
"""

from __future__ import annotations

import hmac
import json
import math

VERSION = 1
REQUESTS = ("hello", "measure", "reset")


class ProtocolError(Exception):
    """A request the controller cannot act on; ``field`` names the offending field."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field = field


def encode(message: dict) -> bytes:
    """One message as UTF-8 JSON (non-finite floats as ``NaN``/``Infinity``, which the checks refuse).

    Returns
    -------
    bytes

    Examples
    --------
    >>> encode({"type": "hello"})
    b'{"type":"hello"}'
    """
    return json.dumps(message, separators=(",", ":")).encode()


def decode(raw: bytes) -> dict:
    """The JSON object in ``raw``.

    Returns
    -------
    dict

    Raises
    ------
    ProtocolError
        When ``raw`` is not a JSON object.

    Examples
    --------
    >>> decode(b'{"type": "hello"}')
    {'type': 'hello'}
    """
    try:
        message = json.loads(raw)
    except (UnicodeDecodeError, ValueError) as exc:
        raise ProtocolError("message", f"not a JSON object: {exc}") from None
    if not isinstance(message, dict):
        raise ProtocolError("message", f"not a JSON object but a {type(message).__name__}")
    return message


def check_request(message: dict, token: str | None, p: int) -> dict:
    """A request's fields, checked: its type, the token (when the controller requires one), and for
    a measurement ``y`` (``p`` finite numbers), ``t`` and ``seq``.

    Returns
    -------
    dict
        ``type``, ``seq`` (int or None), ``t`` (float or None), ``y`` (list of float or None).

    Raises
    ------
    ProtocolError
        Naming the first field that is wrong.

    Examples
    --------
    >>> check_request({"type": "measure", "seq": 3, "t": 0.03, "y": [1.0, 2.0]}, None, 2)["y"]
    [1.0, 2.0]
    >>> check_request({"type": "measure", "y": [1.0]}, None, 2)
    Traceback (most recent call last):
    ...
    eelrom.remote.protocol.ProtocolError: y has 1 values, the controller's ROM has 2 outputs
    """
    kind = message.get("type")
    if kind not in REQUESTS:
        raise ProtocolError("type", f"type must be one of {', '.join(REQUESTS)}, got {kind!r}")
    if token is not None and not (isinstance(message.get("token"), str)
                                  and hmac.compare_digest(message["token"].encode(), token.encode())):
        raise ProtocolError("token", "refused: the token is missing or wrong")
    seq = message.get("seq")
    if seq is not None and (not isinstance(seq, int) or isinstance(seq, bool)):
        raise ProtocolError("seq", f"seq must be an integer, got {seq!r}")
    t = message.get("t")
    if t is not None and (not _number(t) or not math.isfinite(t)):
        raise ProtocolError("t", f"t must be a finite number of seconds, got {t!r}")
    y = message.get("y")
    if kind == "measure":
        if not isinstance(y, list) or not all(_number(v) for v in y):
            raise ProtocolError("y", "y must be a list of numbers")
        if len(y) != p:
            raise ProtocolError("y", f"y has {len(y)} values, the controller's ROM has {p} outputs")
        bad = [i for i, v in enumerate(y) if not math.isfinite(v)]
        if bad:
            raise ProtocolError("y", f"y has {len(bad)} non-finite values (first at index {bad[0]})")
    return {"type": kind, "seq": seq, "t": None if t is None else float(t),
            "y": None if y is None else [float(v) for v in y]}


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)
