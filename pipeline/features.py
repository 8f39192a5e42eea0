"""Stage features: shaft edge lines and DeepLabCut keypoints in rectified pixels ->
data/interim/features/<trajectory>/ (see dvrkds.stages.features)."""

from dvrkds.engine.context import StageContext
from dvrkds.stages import load_settings
from dvrkds.stages.features import Settings, features_trajectory, keypoint_files
from dvrkds.vision.parallel import inner_jobs, start_pool, stop_pool

ctx = StageContext.from_env()
SETTINGS = load_settings(ctx, Settings)
RAW = ctx.input("data/raw")  # the manifest's keypoint paths are relative to it
OUTER, INNER = inner_jobs(len(ctx.items), ctx.jobs)
start_pool(INNER)  # forked before any threaded work (see dvrkds.vision.parallel)


def one(item):
    features_trajectory(item.input("data/interim/sync/{item}"), item.input("data/interim/segment/{item}"),
                        item.input("calib/{calibration}/left.yaml").parent, item.out(0),
                        keypoint_files(item.vars, RAW, item.name), SETTINGS, item.input("data/interim/labels/{item}"))


ctx.map_items(one, jobs=OUTER)
stop_pool()
