"""TIA Portal external source (``.scl``) from the plain IEC text, by one token-level
transform, and back (for the test that the two say the same).

What changes, and nothing else: block and type names are quoted (``FUNCTION_BLOCK
"DtaasAsmc"``, ``st : "DtaasAsmcState"``); each block gets ``{ S7_Optimized_Access :=
'TRUE' }`` and ``VERSION : 0.1``; a function's ``VAR`` becomes ``VAR_TEMP`` (an FC has no
static data); ``BEGIN`` opens each code section; in the code every variable of the block (and
the function's own name, which carries its result) takes the ``#`` prefix, except a field
after ``.`` and a formal parameter before ``:=`` inside a call.
"""

from __future__ import annotations

import re

_TOKEN = re.compile(r"\(\*.*?\*\)|'[^']*'|\"[^\"]*\"|[A-Za-z_][A-Za-z0-9_]*|:=|\S", re.S)
_HEADS = ("FUNCTION_BLOCK", "FUNCTION", "TYPE")
_ATTRIBUTE = "{ S7_Optimized_Access := 'TRUE' }"
_VERSION = "VERSION : 0.1"
_DECLARED = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*(?:\s*,\s*[A-Za-z_][A-Za-z0-9_]*)*)\s*:"
                       r"(?!=)")


def to_scl(iec: str, blocks: tuple[str, ...] = ()) -> str:
    """The ``.scl`` text of a plain-ST file written by :mod:`dtaas.export.st`; ``blocks``
    names the blocks and types of other files that it uses (quoted like its own)."""
    lines = iec.splitlines()
    blocks = {m.group(2) for m in (re.match(r"^(FUNCTION_BLOCK|FUNCTION|TYPE)\s+(\w+)", ln)
                                   for ln in lines) if m} | set(blocks)
    out: list[str] = []
    names: set[str] = set()
    kind, in_code, depth, continued = None, False, 0, False
    for line in lines:
        head = re.match(r"^(FUNCTION_BLOCK|FUNCTION|TYPE)\s+(\w+)(.*)$", line)
        if head:
            kind, name, rest = head.groups()
            rest = "" if kind == "TYPE" else _quote_types(rest, blocks).rstrip()
            out.append(f'{kind} "{name}"{rest}')
            if kind != "TYPE":
                out.append(_ATTRIBUTE)
            out.append(_VERSION)
            names, in_code = {name.upper()}, False
            continue
        if re.match(r"^END_(FUNCTION_BLOCK|FUNCTION|TYPE)\b", line):
            out.append(line)
            kind = None
            continue
        if kind in ("FUNCTION", "FUNCTION_BLOCK") and not in_code:
            stripped = line.strip()
            if continued:                   # an initial list over several lines
                out.append(line)
                continued = not _code(line).rstrip().endswith(";")
                continue
            if stripped == "VAR" and kind == "FUNCTION":
                out.append(line.replace("VAR", "VAR_TEMP"))
                continue
            declared = _DECLARED.match(line)
            if declared and not stripped.startswith("VAR"):
                names |= {n.strip().upper() for n in declared.group(1).split(",")}
                out.append(_quote_types(line, blocks))
                continued = not _code(line).rstrip().endswith(";")
                continue
            if stripped.startswith("VAR") or stripped == "END_VAR" or not stripped:
                out.append(line)
                continue
            out.append("BEGIN")
            in_code = True
        if in_code:
            text, depth = _prefix_code(line, names, blocks, depth)
            out.append(text)
        else:
            out.append(_quote_types(line, blocks))
    return "\n".join(out) + "\n"


def _code(line: str) -> str:
    """``line`` without its comments."""
    return "".join(p for p in _pieces(line) if not p.startswith("(*"))


def _quote_types(line: str, blocks: set[str]) -> str:
    """``st : DtaasAsmcState;`` -> ``st : "DtaasAsmcState";`` (outside comments)."""
    return "".join(f'"{t}"' if t in blocks else t for t in _pieces(line))


def _prefix_code(line: str, names: set[str], blocks: set[str], depth: int) -> tuple[str, int]:
    """One code line with ``#`` on the block's variables and quotes on called blocks;
    ``depth`` is the parenthesis depth at its start (a call may span lines), returned for
    the next line."""
    pieces = _pieces(line)
    tokens = [(k, p) for k, p in enumerate(pieces) if p.strip()]
    out = list(pieces)
    for n, (k, tok) in enumerate(tokens):
        prev = tokens[n - 1][1] if n else ""
        nxt = tokens[n + 1][1] if n + 1 < len(tokens) else ""
        if tok == "(":
            depth += 1
        elif tok == ")":
            depth -= 1
        elif tok.upper() in names and prev != "." and not (depth > 0 and nxt == ":="):
            out[k] = "#" + tok          # the function's own name too: its result
        elif tok in blocks:
            out[k] = f'"{tok}"'
    return "".join(out), depth


def _pieces(line: str) -> list[str]:
    """The line cut into tokens and the text between them (joined, it is the line again)."""
    pieces, pos = [], 0
    for m in _TOKEN.finditer(line):
        if m.start() > pos:
            pieces.append(line[pos:m.start()])
        pieces.append(m.group(0))
        pos = m.end()
    if pos < len(line):
        pieces.append(line[pos:])
    return pieces


def to_iec(scl: str) -> str:
    """The dialect stripped off again: quotes, ``#``, attributes, VERSION and BEGIN gone,
    ``VAR_TEMP`` back to ``VAR``."""
    out = []
    for line in scl.splitlines():
        stripped = line.strip()
        if stripped in (_ATTRIBUTE, _VERSION, "BEGIN"):
            continue
        pieces = _pieces(line)
        text = "".join(p if p.startswith("(*") else
                       p[1:-1] if p.startswith('"') else p.lstrip("#") for p in pieces)
        if text.startswith("TYPE "):
            text += " :"
        out.append("VAR" if text.strip() == "VAR_TEMP" else text)
    return "\n".join(out) + "\n"
