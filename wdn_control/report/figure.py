"""A plotly figure as the plain JSON that plotly.js draws (``{"data": [...], "layout": {...}}``).

The report writes its figures as JSON into the page, so it builds them as dicts and lists
and never as plotly's figure objects, which validate and copy every property as it is set
(most of a report's time, and more than half a second for a night's first report).
Each method writes what plotly's namesake writes, key for key.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


def _merge(into: dict[str, Any], new: dict[str, Any]) -> None:
    """``into`` updated with ``new``, nested dicts merged (plotly's ``update_layout``)."""
    for k, v in new.items():
        if isinstance(v, dict) and isinstance(into.get(k), dict):
            _merge(into[k], v)
        else:
            into[k] = v


@dataclass
class Figure:
    """Traces and layout of one chart (plotly.js's figure JSON)."""

    data: list[dict[str, Any]] = field(default_factory=list)
    layout: dict[str, Any] = field(default_factory=dict)

    def add_trace(self, **trace: Any) -> None:
        """A scatter trace (``go.Scatter``'s properties)."""
        self.data.append({**trace, "type": "scatter"})

    def add_shape(self, **shape: Any) -> None:
        self.layout.setdefault("shapes", []).append(shape)

    def add_hline(self, y: float, *, dash: str, color: str, text: str | None = None) -> None:
        """A horizontal line across the plot at ``y``, labelled at its right end
        (``fig.add_hline(y, line_dash=, line_color=, annotation_text=)``)."""
        self.add_shape(type="line", x0=0, x1=1, xref="x domain", y0=y, y1=y, yref="y",
                       line={"color": color, "dash": dash})
        if text is not None:
            self.layout.setdefault("annotations", []).append(
                {"showarrow": False, "text": text, "x": 1, "xanchor": "right", "xref": "x domain",
                 "y": y, "yanchor": "bottom", "yref": "y"})

    def add_vline(self, x: float, *, dash: str, color: str) -> None:
        """A vertical line across the plot at ``x`` (``fig.add_vline(x, line_dash=, line_color=)``)."""
        self.add_shape(type="line", x0=x, x1=x, xref="x", y0=0, y1=1, yref="y domain",
                       line={"color": color, "dash": dash})

    def update_layout(self, **layout: Any) -> None:
        _merge(self.layout, layout)

    def to_dict(self) -> dict[str, Any]:
        return {"data": self.data, "layout": self.layout}


__all__ = ["Figure"]
