"""CLI subcommands, one module each (see tas_sb3.cli)."""
