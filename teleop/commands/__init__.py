"""The subcommands of the ``teleop`` console script, one module each."""
