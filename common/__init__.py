"""Pieces every room shares and that import nothing else of ours.

- ``errors``: the one exception tree (``CellError`` and its branches).
- ``frames``: 4x4 transform aliases and small SE(3) helpers (``T_parent_child``).
- ``quiet``: ``import_pybullet()``, pybullet without the banner it prints from C.
- ``progress``: the one progress bar of a long command (total, ETA, lines above it).

``controller``, ``states``, ``drivers``, ``perception`` and ``planning`` may all import
``common``; ``common`` imports none of them.
"""
