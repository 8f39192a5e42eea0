"""SurRoL-like simulation API: Psm / Ecm arms and the stereo-endoscope Scene."""

from dvrkds.sim.arm import Arm, Ecm, Psm
from dvrkds.sim.scene import DEFAULT_ECM_Q, DEFAULT_JAW, DEFAULT_PSM_Q, Scene, psm_base_for_view

__all__ = ["Arm", "DEFAULT_ECM_Q", "DEFAULT_JAW", "DEFAULT_PSM_Q", "Ecm", "Psm", "Scene", "psm_base_for_view"]
