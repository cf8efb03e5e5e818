"""The run record: what a run found, typed, and its ``run.json`` form."""
