"""Ground-truth labels from the tracker, and the noisy observation from the joints."""

from dvrkds.labels.observation import T_cam_psm_rcm, observed_pose

__all__ = ["T_cam_psm_rcm", "observed_pose"]
