"""Builders shared by the ingest tests."""

import numpy as np

from app.ingest.events import EventSet, StepEvents


def event_set(cells_per_step) -> EventSet:
    """Events of value 1 at the given (row, col) cells, one list per step after an empty step 0."""
    steps = [StepEvents(np.zeros(0, int), np.zeros(0, int), np.zeros(0))]
    for cells in cells_per_step:
        rows = np.array([r for r, _ in cells], dtype=int)
        cols = np.array([c for _, c in cells], dtype=int)
        steps.append(StepEvents(rows, cols, np.ones(len(cells))))
    return EventSet(theta=1.0, steps=steps)
