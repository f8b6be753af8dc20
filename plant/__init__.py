"""The simulated quadrotor (eq. 3, 13-14): the one model, the built-in plant and the FMU plant."""
