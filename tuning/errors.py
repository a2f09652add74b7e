"""The errors drs reports as one line and exit status 2, bad input caught before (or
instead of) any work, and the exit statuses of an interruption. Every other failure is
a trial's (exit 1) or a bug (a traceback)."""

BAD_INPUT = 2  # what `drs` returns for a DrsError


class DrsError(Exception):
    """A problem the user can fix, as one readable line (analysis/cli.py prints it)."""


class ConfigError(DrsError, ValueError):
    """A problem with an experiment file, its overrides or a command's arguments."""


class RunInUse(ConfigError):
    """Another drs process is writing this run directory."""


INTERRUPTED = 130  # the shell's status for Ctrl-C
TERMINATED = 143  # ... and for SIGTERM (tuning/interrupt.py: SIGTERM stops as Ctrl-C does)
