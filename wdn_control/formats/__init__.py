"""Text that EPANET and operators read and write: INP files, ``[RULES]``, thresholds CSVs.

Built from the model alone; site units (psi, feet) appear only here and in ``export``.
"""
