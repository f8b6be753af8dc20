"""position_ctrl."""
