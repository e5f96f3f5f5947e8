"""Simulated hardware: the pybullet world, generated objects and scenes, the RGB-D
camera, and device emulators that speak the real wire protocols.

- ``urdf``: URDF text generated from ``planning.robots`` (AUBO i5 + Fin Ray gripper,
  KR 270 R2700 + rail dual gripper or spindle), cached under a content hash;
  ``urdf_export``: those robots and the cells as URDF files with STL meshes
  (``cellctl sim urdf``).
- ``layout``: frozen cell layouts (tool cell, log cell): robot bases, furniture, bins,
  stations, camera mounts; defaults for a sensible cell.
- ``world``: ``SimWorld``, one pybullet DIRECT client per run with the robots and
  furniture, ``add_object``, the physics thread, the friction holding rule, cuts on a
  held log (milling error).
- ``physics_plants``: ``JointPlant`` / ``JawPlant`` on the world's robots, and the
  holding, cutting-force and clamp-deflection models.
- ``plants``: the seam between emulators and physics (joint chains, jaws), with
  kinematic plants for emulator tests without a world.
- ``tools``, ``logs``: seeded tool and log meshes with masses and friction.
- ``textures``: ballast and lighting conditions of paper 001.
- ``scenes``, ``scene_io``: seeded scene specs, loading them into a client, scene files.
- ``camera``: the simulated D435i (RGB, depth with noise, instance masks).
- ``rsi_emulator``, ``aubo_emulator``, ``gripper_emulator``: the KUKA RSI robot (UDP),
  the AUBO controller (TCP JSON-RPC), the Modbus RTU grippers (pty).
- ``host``: ``SimHost``, the world, scene and emulators in a process of their own,
  answering the controller's requests (frames, world state, faults to inject).

Entered through one door, ``controller.simwiring``; besides it only ``bench``, the
synthetic-data generators (``perception.synth``, ``perception.synth_calibration``) and
tests import this package (import-linter).
"""

from common.quiet import import_pybullet

# Every module of this package uses pybullet; importing it here, banner silenced, means the
# controller's console (and a spawned sim host child's inherited stdout) never shows it.
import_pybullet()
