"""hil's ``amt-hil`` subcommands, one module each with ``register(subparsers)``,
registered as entry points (pyproject.toml, group ``amt_hil.commands``)."""
