"""Solid shapes of the simulated hand's bodies (chosen; the paper gives none), shared by
physics' PyBullet bodies and the recorder's 3D scene; geometry in services/physics/bodies.py."""

PALM_THICKNESS_M = 0.020  # the palm plate, on top of the palm surface
LINK_WIDTH_M = 0.018  # along world Y, so planar objects at y = 0 touch the links
LINK_THICKNESS_M = 0.010  # in the finger plane; thinner than the tip sphere's diameter
TIP_RADIUS_M = 0.007  # the fingertip sphere, centred on FK's point
