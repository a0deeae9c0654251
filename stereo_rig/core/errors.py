"""The one base of the project's known errors.

Every error that the three packages raise for bad input or a failed device derives from `VisnavError`, so
the command line turns any of them into one line on stderr and exit code 1. It is a ValueError, so that
code catching ValueError (and the tests expecting one) keep working; errors that are also OSErrors
(a lost camera, a file Open3D cannot write) derive from both.
"""


class VisnavError(ValueError):
    """A known error of the project: the message says what is wrong and where (file, line, key)."""
