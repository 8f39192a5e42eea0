"""dvrkds: dVRK recordings to pose-labelled datasets, with a differentiable dVRK simulator."""

__version__ = "0.1.0"
