"""Jobs for the teacher's worker supervisor (``dataset.supervise``) that end as real scenes can:
at once, never (asleep, as a worker on a lock), with an exception, or by the process dying.
Importable by name: the workers are spawned."""

import os
import time


def run(job: tuple[str, int]):
    kind, seed = job
    if kind == "hang":
        time.sleep(600)
    if kind == "boom":
        raise ValueError(f"boom at seed {seed}")
    if kind == "die":
        os._exit(3)
    return kind, seed, os.getpid()
