"""Exports for operators: EPANET rules and INP, SCADA CSV. Site units live only here."""

from wdn_control.export.files import write_exports, export_from_run

__all__ = ["write_exports", "export_from_run"]
