"""The manager's HTML report."""

from wdn_control.report.html import render_report, write_report

__all__ = ["render_report", "write_report"]
