"""The ``fgmc`` command line: one module per command, imported only when used."""
