"""AUBO i5 through the vendor SDK ``pyaubo-sdk`` (ARCS JSON-RPC over TCP 30004).

- ``protocol``: the ``SOF`` frame codec, JSON-RPC messages, method names and return
  codes, as observed from the SDK (its docstring records the findings).
- ``config``: ``AuboConfig``, the driver's frozen configuration.
- ``link``: the SDK session (``RpcClient``) with return codes and SDK exceptions
  mapped onto ``common.errors``.
- ``servo``: online ruckig streaming of ``servoJoint`` targets.
- ``driver``: ``AuboArm``, the ``Arm`` and ``DigitalOut`` implementation.
- ``bench``: round trip, GIL share, servo and stop timings of both links.
"""
