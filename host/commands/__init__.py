"""The CLI layer's command handlers that are more than a few lines (``host/cli.py`` parses and
dispatches)."""
