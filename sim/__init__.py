"""Physical worlds (pymunk dynamics, rendered camera, OpenCV detection) behind fg_motioncomm.running.model_world.World.

Modules: ``sender`` (planar quadrotor flying the waypoints), ``receiver`` (top-down body executing
the commands), ``camera`` (rendered 640 x 480 frames), ``detect`` (OpenCV detection -> pixel or
``None``), ``world`` (``PhysicsWorld``, ``--world physics``), ``pictures`` (``fgmc render``).
Nothing in ``fg_motioncomm.models``, ``estimators`` or ``planners`` imports this package;
``fg_motioncomm.running.world.make_world`` is where it is plugged in. See ``docs/sim.md``.
"""
