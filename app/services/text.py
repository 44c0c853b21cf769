"""Text a person typed or a client made (names, client ids): no control characters (NUL,
line breaks, escapes), which would reach the exports and the logs as they are. The API's
request models (app.api.schemas.Text) and the import of an export (app.services.export)
check the same rule."""

from __future__ import annotations


def no_control_characters(value: str) -> str:
    """`value` unchanged; ValueError naming the first C0 or C1 control character in it."""
    bad = next((c for c in value if ord(c) < 0x20 or 0x7F <= ord(c) < 0xA0), None)
    if bad is not None:
        raise ValueError(f"control characters are not allowed (found U+{ord(bad):04X})")
    return value


def checked_text(value: object, what: str, max_length: int) -> str:
    """`value` if it is a string of 1 to `max_length` characters without control characters;
    otherwise ValueError naming `what`."""
    if not isinstance(value, str) or not 1 <= len(value) <= max_length:
        raise ValueError(f"{what} must be a string of 1 to {max_length} characters")
    try:
        return no_control_characters(value)
    except ValueError as exc:
        raise ValueError(f"{what}: {exc}") from None
