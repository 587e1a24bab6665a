"""The command-line layer: thin typer commands over the library. Heavy imports stay inside the
command functions so that ``exo --help`` starts fast.

Layer (``.importlinter``, held by tests/test_layering.py): the top. May import: any package of
exo_cli; nothing imports it (but ``__main__``).
"""
