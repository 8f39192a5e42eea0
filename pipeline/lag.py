"""Stage lag: the video's lag behind the joints, estimated per trajectory -> data/interim/lag/<trajectory>/lag.json
(see dvrkds.stages.lag)."""

from dvrkds.engine.context import StageContext
from dvrkds.stages import load_settings
from dvrkds.stages.features import keypoint_files
from dvrkds.stages.lag import Settings, lag_trajectory

ctx = StageContext.from_env()
SETTINGS = load_settings(ctx, Settings)
RAW = ctx.input("data/raw")  # the manifest's keypoint paths are relative to it


def one(item):
    calib = item.input("calib/{calibration}/registration.yaml").parent
    lag_trajectory(item.input("data/interim/ingest/{item}"), calib, item.out(0), item.name, SETTINGS,
                   keypoint_files(item.vars, RAW, item.name))


ctx.map_items(one)
