"""TensorBoard events of a run's log rows: the curves SB3 and CleanRL users look for, from the rows
racelab writes to log.csv and losses.csv (`racelab.agents.common.TrainingLogs`). Light to import: the
TensorBoard writer is loaded only when a run opens one."""
from __future__ import annotations

import numbers
from pathlib import Path

EVENTS_DIR = "tensorboard"  # the events' folder in a run directory, beside log.csv


class Events:
    """A run's log rows as TensorBoard scalars (``episode/return``, ``loss/value_loss``, ...) against their
    ``env_step``, flushed at every row, so that ``tensorboard --logdir RUN_DIR`` shows a run's curves
    while it trains. ``fresh``: a new run in the folder (earlier event files go); ``purge_step``: a
    resumed run, whose earlier events from that step on TensorBoard drops."""

    def __init__(self, directory: Path, purge_step: int | None = None, fresh: bool = False):
        if fresh:
            for old in Path(directory).glob("events.out.tfevents.*"):
                old.unlink()
        # Imported here: with torch it costs 0.4 s, which this module's importers (reports, the CLI) need not
        # pay; a training process has it loaded with the agents (racelab.agents.common).
        from torch.utils.tensorboard import SummaryWriter
        self.writer = SummaryWriter(str(directory), purge_step=purge_step)

    def add(self, group: str, row: dict | None) -> None:
        """Every number of `row` (a log row, or one read back from the CSV as text) as ``group/column``."""
        if row is None:
            return
        for key, value in row.items():
            number = _number(value)
            if key != "env_step" and number is not None:
                self.writer.add_scalar(f"{group}/{key}", number, int(float(row["env_step"])))
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()


def _number(value) -> float | None:
    """A log value as a float: numbers and numeric text, True/False as 1/0; None for "" (a missing value)."""
    if isinstance(value, str):
        try:
            return float({"True": 1, "False": 0}.get(value, value))
        except ValueError:
            return None
    return float(value) if isinstance(value, numbers.Real) else None
