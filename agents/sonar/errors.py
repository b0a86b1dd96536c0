"""The one exception family of the sonar agent: every message names the problem."""

from __future__ import annotations


class SonarError(Exception):
    """Base of every sonar-agent error."""


class SonarConfigError(SonarError):
    """A sonar configuration (or calibration file) that cannot be used as given."""


class SonarDaqError(SonarError):
    """The acquisition hardware failed: driver missing, stuck line, error mid-series."""
