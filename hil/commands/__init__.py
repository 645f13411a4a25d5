"""One module per ``amt-hil`` subcommand; each has ``register(subparsers)``."""
