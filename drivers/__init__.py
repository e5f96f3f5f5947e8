"""Devices: small Protocols in ``base`` and one package per device.

- ``base``: ``Arm``, ``Gripper``, ``Camera``, ``DigitalOut`` and their value objects.
- ``kuka_rsi/``: KUKA RSI (XML over UDP) driver and protocol code.
- ``aubo/``: AUBO i5 through the vendor SDK ``pyaubo-sdk``.
- ``gripper/``: Modbus RTU stepper grippers (Fin Ray, rail dual gripper).
- ``camera/``: RealSense D435i through ``pyrealsense2``.
- ``sim/``: simulated hardware; emulators speak the same wire protocols.
- ``_template``: how to add a driver.

Lifecycle of every driver: ``__init__`` only configures, ``connect(timeout_s=...)``
touches the device, ``close()`` releases it; each is a context manager.
"""
