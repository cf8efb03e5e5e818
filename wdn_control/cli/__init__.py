"""The command line: thin commands over ``ops``, and their rendering."""

from wdn_control.cli.commands import app, main

__all__ = ["app", "main"]
