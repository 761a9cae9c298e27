"""CLI subcommands of sp-motion (one module each: add_arguments / run)."""
