"""Typed errors of the model layer: each says what failed, where, and what to do."""

from __future__ import annotations


class ModelError(Exception):
    """Base of every error raised by ``agrivln.models``."""


class ModelConfigError(ModelError):
    """The model cannot be built: unknown prefix, missing key, missing optional extra."""


class ModelRequestError(ModelError):
    """The server refused the request for a reason retrying cannot fix (400, 401, 403, 404).

    Attributes:
        status_code: The HTTP status the server answered with.
        url: The URL that answered.
    """

    def __init__(self, message: str, *, status_code: int | None = None, url: str = "") -> None:
        super().__init__(message)
        self.status_code = status_code
        self.url = url


class ModelQuotaError(ModelRequestError):
    """The account's quota or credit is exhausted (HTTP 429 ``insufficient_quota``, 402)."""


class ModelUnavailableError(ModelError):
    """Transient faults kept happening until the retries or the time budget were spent."""


class ModelEmptyReplyError(ModelUnavailableError):
    """The server kept answering with no choices or an empty text."""


__all__ = [
    "ModelConfigError",
    "ModelEmptyReplyError",
    "ModelError",
    "ModelQuotaError",
    "ModelRequestError",
    "ModelUnavailableError",
]
