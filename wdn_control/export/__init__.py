"""Exports for operators: EPANET rules and INP, SCADA CSV. Site units live only here."""

from wdn_control.export.files import export_from_run, write_exports

__all__ = ["write_exports", "export_from_run"]
