"""The error for bad input: what the user gave is wrong, not the code."""
from __future__ import annotations


class InputError(ValueError):
    """Bad input found while a command runs: an unknown task, a checkpoint that does not match its
    config, a malformed episode file. The message names the bad value and what is allowed. The
    ``moto-rl`` command prints it as one error line (exit code 2) instead of a traceback; any other
    exception keeps its traceback. A ``ValueError``, so code that catches those catches it too."""
