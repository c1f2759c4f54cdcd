"""The controller and the plant in separate processes: a JSON message protocol over ZeroMQ.

``protocol``: the messages and their checks; ``server``: a :class:`~eelrom.control.Controller`
answering measurements with inputs (``eelrom serve``); ``client``: the plant's side, which
reconnects after a restart of either side; ``plant``: eelrom's FEM robot as a plant paced in
real time (``eelrom plant``). docs/remote.md describes the protocol.
"""
