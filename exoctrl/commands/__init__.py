"""One module per ``exoctrl`` subcommand (``HELP``, ``configure(parser)``, ``run(args) -> int``)."""
