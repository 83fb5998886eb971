"""The typer layer: parse, call the core through the I/O layer, report."""
