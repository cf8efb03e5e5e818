"""The one thing an executor and the loop share about time: a batch given up at its
deadline. Its own module so that a pool worker, which imports the executors, does not
import the optimizer's models (scikit-learn: a second or more before a night's first
batch)."""

from __future__ import annotations


class DeadlinePassed(Exception):
    """An executor gave up a batch whose results were still outstanding at the deadline."""

    def __init__(self, outstanding: int, of: int) -> None:
        super().__init__(f"the deadline passed with {outstanding} of {of} evaluation(s) of the "
                         "batch outstanding: the batch was given up")
        self.outstanding, self.of = outstanding, of
