"""The one exception type the method raises for bad input.

Every check that rejects what a caller sent raises :class:`InputError` with a message that names
the field and the limit, so the service can map it to a 4xx answer without parsing text.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad input: wrong shape, too few points, non-finite values, a parameter out of range.

    Attributes:
        field: the name of the offending argument or request field (``"points"``, ``"gain"``…).
        code: a short machine code (``"too_few_points"``, ``"bad_shape"``…).
        status: the HTTP status a service answers with: 422 (bad), 413 (too large).
    """

    def __init__(self, message: str, *, field: str, code: str = "invalid_input",
                 status: int = 422) -> None:
        super().__init__(message)
        self.message = message
        self.field = field
        self.code = code
        self.status = status

    def to_dict(self) -> dict:
        return {"code": self.code, "message": self.message, "field": self.field,
                "status": self.status}
