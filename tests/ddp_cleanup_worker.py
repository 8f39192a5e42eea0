"""Run by tests/test_ddp.py under torchrun: process 1 is slow to write its file into a shared folder
that process 0 removes through `when_all_done`; process 1 fails if the folder went too early."""

import sys
import time
from pathlib import Path
import shutil

from dvrkds.correction.distributed import process_group, when_all_done, world


def main(folder: str) -> None:
    shared = Path(folder)
    with process_group():
        rank = world()[0]
        if rank == 1:
            time.sleep(1.0)  # a rank still saving its last resume state
            (shared / "rank1.json").write_text("{}")
        when_all_done(lambda: shutil.rmtree(shared))


if __name__ == "__main__":
    main(sys.argv[1])
