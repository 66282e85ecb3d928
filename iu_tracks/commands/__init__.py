"""One module per command: `register(subparsers) -> parser` and `run(args) -> exit status`."""
