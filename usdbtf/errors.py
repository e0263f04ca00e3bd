"""Errors that reach the user as one line on stderr and a defined exit code."""

EXIT_OK = 0
EXIT_FAILED = 1  # the job ran and failed: unreadable input, bad geometry, I/O errors
EXIT_USAGE = 2  # the command line was wrong: unknown or out-of-range options


class UsdbtfError(Exception):
    """A failure the user can act on; its message is printed as one line."""

    exit_code = EXIT_FAILED


class InputError(UsdbtfError):
    """The input stage or file cannot be baked (missing, unparsable, invalid geometry)."""


class UsageError(UsdbtfError):
    """An option or argument is invalid."""

    exit_code = EXIT_USAGE


class Cancelled(UsdbtfError):
    """The caller's cancel token was set (usdbtf.hook.process_stage): the bake in progress left
    nothing behind."""

    exit_code = 130


class Terminated(KeyboardInterrupt):
    """SIGTERM (how a farm manager cancels a job), raised in the main thread like Ctrl-C so that
    the same cleanup runs: temporary folders removed, earlier output left as it was."""

    exit_code = 143
