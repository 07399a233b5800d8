"""How a stream fails: `Close` (an error message, then a close code), and the checks every
message goes through first (its size, its JSON)."""

from __future__ import annotations

import orjson

from service.platform import strict_json
from service.platform.errors import ProblemError, format_loc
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
    """A text message as a JSON object, or Close 1007: what the HTTP bodies refuse (a key
    given twice, nesting deeper than `strict_json.MAX_DEPTH`) is refused here too, from the
    same parser. orjson reads the common message; a message it refuses (NaN literals, huge
    integers, deep nesting), or one where a key may repeat, is read by the strict parser."""
    try:
        message = orjson.loads(text)
    except orjson.JSONDecodeError:
        message = _strict(text)
    else:
        # Every key and string in the text has two quotes (an escaped quote adds one). When
        # the text has exactly those of the object's keys and top-level strings, no key was
        # given twice and nothing nested holds a string: orjson's reading stands. Anything
        # else (a sample frame never has it; a start message's axes do) is read strictly.
        if isinstance(message, dict):
            strings = sum(isinstance(value, str) for value in message.values())
            if text.count('"') != 2 * (len(message) + strings):
                message = _strict(text)
    if not isinstance(message, dict):
        raise invalid("a text message must be a JSON object")
    return message


def _strict(text: str):
    try:
        return strict_json.loads(text.encode("utf-8", errors="surrogatepass"))
    except ProblemError as exc:  # the body's errors, placed in the message
        found = [
            (f"{format_loc(e['loc'])}: " if len(e["loc"]) > 1 else "") + e["msg"]
            for e in exc.errors or ()
        ]
        detail = "; ".join(found) or exc.detail or ""
        raise invalid(f"invalid JSON: {detail.removeprefix('Invalid JSON: ')}") from None
