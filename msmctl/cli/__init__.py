"""Command-line interface: ``main.py`` holds the typer app, one file per command."""
