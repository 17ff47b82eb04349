"""The one error type that means "the input is wrong": the command line says it in one line and exits 2.

Every check of a user's input (an option, a config or calibration file, a study, a scene's variant,
a name that is not a plain name) raises :class:`UserError` with a message that names the field and
what is allowed. It is a ``ValueError``, so a script may catch either. Anything else that escapes a
command is a bug of saps-mjx, and the command line shows its traceback.
"""


class UserError(ValueError):
    """Bad input, said in one line that names the field and what is allowed."""
