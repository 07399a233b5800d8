"""How a stream fails: `Close` (an error message, then a close code), and the checks every
message goes through first (its size, its JSON)."""

from __future__ import annotations

import json

import orjson

from service.schemas.stream import CloseCode, ErrorMessage


class Close(Exception):
    """End the stream: send an error message (when `status`), then close with `code`;
    `retry_after_s`, when given, tells the client how long to wait before starting again."""

    def __init__(
        self,
        code: int,
        status: int | None = None,
        detail: str = "",
        retry_after_s: int | None = None,
    ) -> None:
        super().__init__(detail)
        self.code, self.status, self.detail = code, status, detail
        self.retry_after_s = retry_after_s

    def error_message(self) -> str | None:
        """The error message to send before closing (None: close without one)."""
        if self.status is None:
            return None
        error = ErrorMessage(
            type="error", status=self.status, detail=self.detail, retry_after_s=self.retry_after_s
        )
        return error.model_dump_json(exclude_none=True)


def invalid(detail: str) -> Close:
    return Close(CloseCode.INVALID, 422, detail)


def check_size(frame: str | bytes, max_bytes: int) -> None:
    """Close with 413 when a frame is larger than `max_bytes` (text: as UTF-8)."""
    n = len(frame)
    if n > max_bytes or (
        isinstance(frame, str) and 4 * n > max_bytes and len(frame.encode()) > max_bytes
    ):
        raise Close(CloseCode.TOO_BIG, 413, f"frame larger than {max_bytes} bytes")


def parse_json(text: str) -> dict:
    """A text message as a JSON object, or Close 1007."""
    try:
        message = orjson.loads(text)
    except orjson.JSONDecodeError:
        try:  # what orjson refuses and the standard accepts (NaN literals, huge integers)
            message = json.loads(text)
        except ValueError as exc:
            raise invalid(f"invalid JSON: {exc}") from exc
        except RecursionError:  # nested deeper than orjson's 1,024 levels and Python's stack
            raise invalid("invalid JSON: nested too deeply") from None
    if not isinstance(message, dict):
        raise invalid("a text message must be a JSON object")
    return message
