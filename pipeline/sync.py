"""Stage sync: stereo pairs at sync.rate_hz, joints at their instants (stamp minus the video lag) -> data/interim/sync/<trajectory>/
(see dvrkds.stages.sync)."""

from dvrkds.engine.context import StageContext
from dvrkds.stages import load_settings
from dvrkds.stages.sync import Settings, sync_trajectory

ctx = StageContext.from_env()
SETTINGS = load_settings(ctx, Settings)


def one(item):
    sync_trajectory(item.input("data/interim/ingest/{item}"), item.input("data/interim/lag/{item}"), item.out(0), SETTINGS)


ctx.map_items(one)
