"""attitude_ctrl."""
