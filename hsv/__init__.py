"""The ``hsv`` command: one entry point with subcommands for every user-facing job."""
