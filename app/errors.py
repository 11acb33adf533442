"""The one exception type the CLI turns into a single clear line and a non-zero exit."""

from __future__ import annotations


class FloorlpError(Exception):
    """A user-facing error: bad input, bad option, nothing found. The message is the whole story."""

    exit_code = 1


class UsageError(FloorlpError):
    """A bad option or option combination (exit code 2, like argparse)."""

    exit_code = 2
