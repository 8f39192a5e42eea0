"""Batched, differentiable dVRK kinematics (PSM + Large Needle Driver, ECM) in torch."""

from dvrkds.kinematics.arms import (
    PSM_FRAME_NAMES,
    WRIST_FRAME_NAMES,
    ecm_fk,
    ecm_frames,
    psm_fk,
    psm_link_frames,
    psm_rollbase,
    wrist_frames,
)
from dvrkds.kinematics.chain import chain_fk, chain_frames, dh_transforms
from dvrkds.kinematics.parametrization import (
    THETA_DIM,
    THETA_NAMES,
    theta_from_joints,
    theta_to_eef,
    theta_to_frames,
    theta_to_rollbase,
)
from dvrkds.kinematics.tables import (
    ECM_LINKS,
    LARGE_NEEDLE_DRIVER_400006,
    LARGE_NEEDLE_DRIVER_420006,
    PSM_TOOLTIP_OFFSET,
    TOOLS,
    ChainTable,
    DHLink,
    ToolTable,
    ecm_table,
    psm_table,
)

__all__ = [name for name in dir() if not name.startswith("_")]
