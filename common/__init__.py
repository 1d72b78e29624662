"""Project-wide leaf: the error types every room raises (errors), JSON output (jsonutil)
and the progress display (progress). Imports nothing of the project."""
