"""One module per state of the cell machine; each knows only the services it is handed.

- ``table``: the state tree and transition table (data; the diagram comes from it).
- ``faults``: fault causes, recovery actions, which state can raise which cause.
- ``services``: the Protocols and value objects states call (devices, perception, planner, jobs).
- ``base``: the ``State`` contract, ``Outcome``, ``StepContext``, ``RunState``.
- ``init``, ``selfcheck``, ``perceive``, ``plan``, ``approach``: one state each.
- ``grasp``: ``Grasp_Open/Close/Verify/Lift``; ``work``: ``Work_Transfer_*`` and
  ``Work_Mill_*``; ``recover``: ``Recover_Halt/Diagnose/Retreat/Release/Rehome``
  (substates that share data live with their parent).
- ``operator``: ``Paused``, ``EStop``, ``Done``, ``Failed``.
- ``registry``: path → state instance, per cell. ``_template``: how to add a state.
"""
