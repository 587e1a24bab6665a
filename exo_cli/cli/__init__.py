"""The command-line layer: thin typer commands over the library. Heavy imports stay inside the
command functions so that ``exo --help`` starts fast."""
