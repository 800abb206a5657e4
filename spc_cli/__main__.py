"""``python -m spc_cli``: the same command line as ``spc``."""

from .cli import main

main()
