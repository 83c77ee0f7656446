"""Pure maths of the QDD hand: parameters, differential transmission, encoder, finger
kinematics, impedance laws, FOC current control and the static efficiency model."""
