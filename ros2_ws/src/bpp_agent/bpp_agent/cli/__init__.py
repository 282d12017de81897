"""The bpp command line: one dispatcher (main.py), one module per subcommand."""


class CommandError(Exception):
    """A user-facing error: printed as `bpp <cmd>: error: ...`, exit code 2, no traceback."""
