"""Physical worlds (pymunk dynamics, rendered camera, OpenCV detection) behind fg_motioncomm.experiment.world.World."""
