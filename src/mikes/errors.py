"""The one exception family of mikes: a bad input that the user must fix.

Commands catch :class:`MikesError` at the top, print its one-line message and exit with status
2; anything else is a bug and keeps its traceback.
"""


class MikesError(Exception):
    """A problem with an input (file, config, device, request); ``str()`` is one line."""
