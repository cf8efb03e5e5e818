"""The terminal consoles: plain text, and nothing from the data reaches the terminal as a
control sequence."""

from __future__ import annotations

import re

from rich.console import Console
from rich.segment import Segment

# C0 and C1 control characters but tab and newline: an id from an INP or a CSV that holds
# ESC could otherwise move the cursor, recolour or retitle the operator's terminal
_CONTROL = re.compile(r"[\x00-\x08\x0b-\x1f\x7f-\x9f]")


def plain_text(text: str) -> str:
    """``text`` with every control character (ESC, BEL, CR...) shown as ``?``."""
    return _CONTROL.sub("?", text)


class PlainConsole(Console):
    """A rich console that never passes a control character of the data to the terminal:
    every segment's text is cleaned (:func:`plain_text`) after layout; rich's own styles
    are not text and stay."""

    def render(self, renderable, options=None):  # type: ignore[override]
        for seg in super().render(renderable, options):
            if seg.control is None and _CONTROL.search(seg.text):
                yield Segment(plain_text(seg.text), seg.style)
            else:
                yield seg
