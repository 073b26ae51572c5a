"""The user-facing command `pam-actuator` and its subcommands (one module each)."""
