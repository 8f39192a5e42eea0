"""Stage segment: tool masks per camera -> data/interim/segment/<trajectory>/ (see dvrkds.stages.segment)."""

from dvrkds.engine.context import StageContext
from dvrkds.stages import load_settings
from dvrkds.stages.segment import Settings, segment_trajectory
from dvrkds.vision.parallel import inner_jobs, start_pool, stop_pool

ctx = StageContext.from_env()
SETTINGS = load_settings(ctx, Settings).at_root(ctx.root)  # a relative segment.masks_dir is under the workspace
OUTER, INNER = inner_jobs(len(ctx.items), ctx.jobs)
start_pool(INNER)  # forked before any threaded work (see dvrkds.vision.parallel)


def one(item):
    segment_trajectory(item.input("data/interim/rectify/{item}"), item.input("data/interim/labels/{item}"), item.out(0), item.name,
                       SETTINGS)


ctx.map_items(one, jobs=OUTER)
stop_pool()
