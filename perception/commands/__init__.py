"""CLI subcommands provided by perception (one module each: add_arguments / run)."""
