"""Stage rectify: rectified stereo images and P_left / P_right -> rectify/<trajectory>/ (under data/interim)
(see dvrkds.rectification)."""

from dvrkds.rectification import rectify_trajectory
from dvrkds.stages.context import StageContext
from dvrkds.vision.parallel import inner_jobs, start_pool, stop_pool

ctx = StageContext.from_env()
QUALITY = int(ctx.param("rectify.jpeg_quality", 95))
INTERP = str(ctx.param("rectify.interpolation", "linear"))
OUTER, INNER = inner_jobs(len(ctx.items), ctx.jobs)
start_pool(INNER)  # forked before any threaded work (see dvrkds.vision.parallel)


def one(item):
    # deps: ingest/{item}, sync/{item}, calib/{set}/left.yaml, calib/{set}/right.yaml
    rectify_trajectory(item.dep(0), item.dep(1), item.dep(2).parent, item.out(0), item.name, QUALITY, INTERP)


ctx.map_items(one, jobs=OUTER)
stop_pool()
