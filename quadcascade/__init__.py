"""quadcascade: cascaded NMPC for quadrotors as a co-simulation (CLI, runner, scenarios, metrics)."""

__version__ = "0.1.0"
