"""Sub-commands of the ``pedmpc`` command line (one module each)."""
