"""Work done ahead of production, with the cell's config and job store.

- ``calibrate``: ``cellctl calibrate intrinsics|handeye`` from a views directory (or views
  the simulator renders, ``--sim``).
- ``plan_logs``: ``cellctl plan logs``, paper 000's MOEA/D grasps of every catalogued log,
  stored beside the jobs.

Only the command line imports this package.
"""
