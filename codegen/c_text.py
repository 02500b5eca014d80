"""Text a user controls, made safe for generated C: comment text and string literals.

Anything a person or a factory supplies (a path, a device name, the command line, a serial
number) may hold ``*/``, newlines, a backslash before the end of a line, trigraphs (``??/`` is a
backslash to a C99 compiler), control characters or non-ASCII text. Printed raw into a comment
it can end the comment and inject code; printed raw into a string literal it can end the
literal. The functions here make such text inert and reversible:

* :func:`comment` gives printable ASCII that can stand anywhere inside a ``/* ... */`` comment:
  no ``*`` at all (so neither ``*/`` nor ``/*`` can form), no ``?`` (no trigraph), no backslash
  except as the start of an escape (so no line splice), no control or non-ASCII character, no
  leading or trailing blank. Escapes are ``\\xHH`` (one byte below 0x80), ``\\uHHHH`` and
  ``\\UHHHHHHHH`` (a code point), always of exactly that length; :func:`uncomment` reverses them.
* :func:`comment_lines` cuts that text into lines of at most a given width, never inside an
  escape, so that a 4 KB path stays within C99's 4095-character logical line.
* :func:`string_literal` gives a C99 string literal, quotes included, whose bytes are the text's
  UTF-8 encoding: ``\\"``, ``\\\\``, ``\\?`` and three-digit octal escapes for everything outside
  printable ASCII (octal, not ``\\x``, which would swallow a following hex digit; not ``\\u``,
  which C99 forbids below U+00A0). :func:`unstring` reverses it.

Undecodable bytes of a file name arrive in Python as lone surrogates (``os.fsdecode``); both
encodings carry them through (``\\uDCxx``; UTF-8 with ``surrogatepass``), so the text reads back
exactly.

:class:`UserText` marks a user's string for the templates: it has no ``str()``, so the only way
it reaches generated text is through the ``c_comment`` or ``c_string`` filter
(:func:`install_filters`), and a template that forgets the filter fails instead of emitting it.

>>> comment("p*/ int x; /*")
'p\\\\x2a/ int x; /\\\\x2a'
>>> uncomment(comment("a??/\\nb")) == "a??/\\nb"
True
>>> string_literal('SN-7 "q"')
'"SN-7 \\\\"q\\\\""'
"""

from __future__ import annotations

import re

__all__ = ["UserText", "comment", "uncomment", "comment_lines", "string_literal", "unstring",
           "install_filters", "UnescapedUserText"]

#: Printable ASCII that stands for itself in comment text.
_COMMENT_PLAIN = frozenset(chr(c) for c in range(0x20, 0x7F)) - {"*", "?", "\\"}
_COMMENT_ESCAPE = re.compile(r"\\(?:x([0-9a-f]{2})|u([0-9a-f]{4})|U([0-9a-f]{8}))")
_COMMENT_TOKEN = re.compile(r"\\x[0-9a-f]{2}|\\u[0-9a-f]{4}|\\U[0-9a-f]{8}|[^\\]")


class UnescapedUserText(TypeError):
    """A template tried to print a :class:`UserText` without an escaping filter."""


class UserText:
    """A string a user controls, which generated C may only hold escaped.

    ``str(UserText(...))`` raises :class:`UnescapedUserText`; use :func:`comment` or
    :func:`string_literal` (the templates' ``c_comment`` and ``c_string`` filters).
    """

    __slots__ = ("text",)

    def __init__(self, text: str):
        if not isinstance(text, str):
            raise TypeError(f"UserText needs a str, not {type(text).__name__}")
        self.text = text

    def __str__(self) -> str:
        raise UnescapedUserText(f"user text {self.text[:40]!r} reached a template without the "
                                f"c_comment or c_string filter")

    def __format__(self, spec: str) -> str:
        return self.__str__()

    def __repr__(self) -> str:
        # Escaped too: a template's pprint filter prints the repr.
        return f"UserText('{comment(self.text)}')"

    def __eq__(self, other) -> bool:
        return isinstance(other, UserText) and other.text == self.text

    def __hash__(self) -> int:
        return hash(("UserText", self.text))


def _text(value) -> str:
    if isinstance(value, UserText):
        return value.text
    if isinstance(value, str):
        return value
    raise TypeError(f"expected text, got {type(value).__name__}")


def _escape_char(ch: str) -> str:
    code = ord(ch)
    if code < 0x80:
        return f"\\x{code:02x}"
    if code <= 0xFFFF:
        return f"\\u{code:04x}"
    return f"\\U{code:08x}"


def comment(value) -> str:
    """``value`` as text safe anywhere inside a C block comment (see the module docstring)."""
    text = _text(value)
    out = [ch if ch in _COMMENT_PLAIN else _escape_char(ch) for ch in text]
    # Leading and trailing blanks: escaped, so that trimming editors cannot change the text.
    if out and out[0] == " ":
        out[0] = "\\x20"
    if out and out[-1] == " ":
        out[-1] = "\\x20"
    return "".join(out)


def uncomment(escaped: str) -> str:
    """The text :func:`comment` was given (inverse of :func:`comment`)."""
    def one(m: re.Match) -> str:
        return chr(int(next(g for g in m.groups() if g is not None), 16))
    return _COMMENT_ESCAPE.sub(one, escaped)


def comment_lines(value, width: int = 96) -> list[str]:
    """:func:`comment` of ``value`` cut into pieces of at most ``width`` characters, never
    inside an escape; joined without separator they give :func:`comment` of ``value`` (up to
    blanks at the cuts, which are escaped: a piece never starts or ends with a blank, so
    trimming trailing whitespace cannot change the text). :func:`uncomment` of the joined
    pieces is the original text.
    """
    if width < 10:
        raise ValueError("width must be at least 10 (the longest escape is 10 characters)")
    budget = width - 6  # room to escape a blank at either end of a piece
    pieces: list[list[str]] = [[]]
    size = 0
    for tok in _COMMENT_TOKEN.findall(comment(value)):
        if size + len(tok) > budget and pieces[-1]:
            pieces.append([])
            size = 0
        pieces[-1].append(tok)
        size += len(tok)
    for piece in pieces:
        for k in (0, -1):
            if piece and piece[k] == " ":
                piece[k] = "\\x20"
    return ["".join(piece) for piece in pieces]


_STRING_PLAIN = frozenset(chr(c) for c in range(0x20, 0x7F)) - {'"', "\\", "?"}
_STRING_SIMPLE = {'"': '\\"', "\\": "\\\\", "?": "\\?"}
_STRING_ESCAPE = re.compile(r'\\(?:([0-7]{3})|(["\\?]))')


def string_literal(value) -> str:
    """``value`` as a C99 string literal (with its quotes) holding the text's UTF-8 bytes."""
    text = _text(value)
    out = ['"']
    for byte in text.encode("utf-8", "surrogatepass"):
        ch = chr(byte)
        if ch in _STRING_PLAIN:
            out.append(ch)
        elif ch in _STRING_SIMPLE:
            out.append(_STRING_SIMPLE[ch])
        else:
            out.append(f"\\{byte:03o}")
    out.append('"')
    return "".join(out)


def unstring(literal: str) -> str:
    """The text :func:`string_literal` was given (inverse of :func:`string_literal`)."""
    if len(literal) < 2 or literal[0] != '"' or literal[-1] != '"':
        raise ValueError(f"not a C string literal: {literal[:40]!r}")
    body = literal[1:-1]
    data = bytearray()
    pos = 0
    for m in _STRING_ESCAPE.finditer(body):
        data += body[pos:m.start()].encode("ascii")
        data += bytes([int(m.group(1), 8)]) if m.group(1) else m.group(2).encode("ascii")
        pos = m.end()
    data += body[pos:].encode("ascii")
    return data.decode("utf-8", "surrogatepass")


def _refuse_user_text(value):
    if isinstance(value, UserText):
        raise UnescapedUserText(f"user text {value.text[:40]!r} printed without the c_comment "
                                f"or c_string filter")
    return value


def install_filters(env) -> None:
    """Give a Jinja2 environment the ``c_comment``, ``c_comment_lines`` and ``c_string``
    filters, and make it refuse to print a :class:`UserText` that went through none of them."""
    env.filters["c_comment"] = comment
    env.filters["c_comment_lines"] = comment_lines
    env.filters["c_string"] = string_literal
    env.finalize = _refuse_user_text
