"""`python -m racelab train --resume DIR`: continue the run in progress in a run directory, a single
run's (`racelab.experiments.training`) or a curriculum's (`racelab.experiments.curriculum`), with the
configuration its ``in_progress/run.json`` records."""
from __future__ import annotations

from pathlib import Path

from racelab.experiments.curriculum import train_curriculum_run
from racelab.experiments.records import IN_PROGRESS, RUN_FILE
from racelab.experiments.training import RESUME_EVERY, in_progress_config, train_run


def resume_run(out: str | Path, progress: bool = True, resume_every: int = RESUME_EVERY) -> dict:
    """Continue the run in progress in ``out`` with its own configuration (``train --resume DIR``), a
    curriculum's (`racelab.experiments.curriculum`) too."""
    wanted = in_progress_config(Path(out))
    if wanted is None:
        raise FileNotFoundError(f"{out} has no run in progress to resume (no {Path(out) / IN_PROGRESS / RUN_FILE}); "
                                "start one with racelab train ALGORITHM --out DIR")
    config = {k: tuple(v) if isinstance(v, list) else v for k, v in wanted["config"].items()}
    if "curriculum" in wanted:
        return train_curriculum_run(wanted["curriculum"], wanted["steps"], wanted["seed"], out, wanted["algorithm"],
                                    wanted["env_id"], progress=progress, resume_every=resume_every,
                                    env_kwargs=wanted.get("env_kwargs"), **config)
    keys = ("algorithm", "env_id", "track", "steps", "seed")
    return train_run(*(wanted[k] for k in keys), out=out, demos=wanted["demos"], progress=progress,
                     resume_every=resume_every, env_kwargs=wanted.get("env_kwargs"), **config)
