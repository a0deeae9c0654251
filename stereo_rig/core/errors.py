"""The one base of the project's known errors.

Every error that the three packages raise for bad input or a failed device derives from `VisnavError`, so
the command line turns any of them into one line on stderr and exit code 1. It is a ValueError, so that
code catching ValueError (and the tests expecting one) keep working; errors that are also OSErrors
(a lost camera, a file Open3D cannot write) derive from both.
"""
import contextlib


class VisnavError(ValueError):
    """A known error of the project: the message says what is wrong and where (file, line, key)."""


@contextlib.contextmanager
def decoding(error: type[VisnavError], where, what: str):
    """Around a third-party decoder of outside bytes (scipy's loadmat, OpenCV's FileStorage, pymavlink, ...): any
    exception it raises on damaged input becomes `error` saying that `where` (a file) is not a readable `what`.
    The project's own errors, and an ImportError (the decoder's library missing), pass through."""
    try:
        yield
    except (VisnavError, ImportError):       # the project's own errors, and a library not installed: not damage
        raise
    except Exception as exc:  # noqa: BLE001 - a decoder's errors on damaged bytes are of any type
        raise error(f"{where}: not a readable {what} ({type(exc).__name__}: {str(exc)[:200]})") from None
