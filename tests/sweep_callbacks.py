"""A Hydra callback for the sweep tests: each job, in the process that runs it, records its pid
and waits until every job of the sweep has started — so a launcher that ran the jobs one after
another in one process fails the test (by timeout) instead of passing it by luck of timing."""

from __future__ import annotations

import os
import time
from pathlib import Path

from hydra.experimental.callback import Callback


class StartTogether(Callback):
    def __init__(self, directory: str, jobs: int, timeout: float = 300.0) -> None:
        self.directory, self.jobs, self.timeout = Path(directory), int(jobs), float(timeout)

    def on_job_start(self, config, **kwargs) -> None:
        self.directory.mkdir(parents=True, exist_ok=True)
        (self.directory / f"{os.getpid()}.pid").write_text(f"{config.hydra.job.num}\n")
        deadline = time.monotonic() + self.timeout
        while len(list(self.directory.glob("*.pid"))) < self.jobs:
            if time.monotonic() > deadline:
                raise RuntimeError(f"{self.jobs} jobs did not start together within {self.timeout:.0f} s")
            time.sleep(0.05)
