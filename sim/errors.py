"""The one exception type that ``sim/`` raises for bad input.

The CLI prints ``error: <message>`` and exits with status 2, so every message
is a single self-contained line that names the offending file or value.
"""


class SimError(Exception):
    """Bad input or a simulator failure, with a one-line message for the user."""
