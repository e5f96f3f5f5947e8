"""The services the states call, one module per service and cell (``states.services``
Protocols implemented from ``perception``, ``planning`` and ``drivers``).

- ``devices``: ``CellDevices``, the ``Devices`` service over the real drivers, built from
  the ``[devices.*]`` tables (AUBO, KUKA RSI, Fin Ray and rail grippers, RSI outputs, the
  RealSense), with the approach interlock and paper 001's self-check.
- ``perception``: ``CellPerception``, one frame → targets for either cell (the detector's
  or the rendered masks, localised with the measured depth).
- ``tool_planner``: ``ToolPlanner``, a tool target → approach, grasp, lift and carry.
- ``log_localiser``: ``LogLocaliser``, masks + depth registered to each log's scan.
- ``log_planner``: ``LogPlanner``, stored or on-the-fly MOEA/D grasps, milling per joint.
- ``milling``: ``HostMilling``, the measured milling error of a cut.
- ``fakes``: in-process fakes of every service, for the states' own tests.
- ``_template``: how to add a service.

Nothing here imports ``controller``, ``bench``, ``report`` or ``offline`` (import-linter).
"""
