"""Run exported IEC 61131-3 Structured Text, to check it sample by sample against Python.

:meth:`StProgram.parse` parses ST with blark (the ``export`` extra) and compiles it once into
Python source: a class per STRUCT, a function per FUNCTION and a class per FUNCTION_BLOCK
whose ``_run`` method is the body. :meth:`StProgram.block` makes an :class:`StInstance`;
calling it sets VAR_INPUTs and runs the body once. LREAL is a Python float, so the
arithmetic is the PLC's IEEE double arithmetic, operation for operation.

The subset (what the exporter emits; anything else is an :class:`~dtaas.errors.InputError`
naming the line):

* ``TYPE T : STRUCT ... END_STRUCT END_TYPE`` with scalar fields (optional initial value),
  nested STRUCTs and one-dimensional ``ARRAY[lo..hi] OF <scalar>`` (zero-filled, or given
  an initial list ``[1.0, -2.5E-3, 3(0.0)]``: elements left over take the type's default).
* FUNCTION with VAR_INPUT (by value; a STRUCT or ARRAY input is copied), VAR_IN_OUT (STRUCT
  or ARRAY, by reference), VAR (reset to its initial value at every call) and VAR CONSTANT;
  the result is assigned to the function's name and ``RETURN;`` exits.
* FUNCTION_BLOCK and PROGRAM with VAR_INPUT, VAR_OUTPUT, VAR (all retained between calls)
  and VAR CONSTANT. A VAR may be an instance of a FUNCTION_BLOCK: called as a statement
  with its inputs by name (``fb(x := 1.0, reset := TRUE);``), its inputs, outputs and (as
  CODESYS, TwinCAT and TIA Portal allow, for reading) its VARs read as ``fb.y``,
  ``fb.st.nodes``; only its inputs may be assigned from outside.
* Types LREAL (float), REAL (float rounded to single precision on every store; arithmetic in
  double), DINT and INT (int, not wrapped at 32 or 16 bits: ``/`` truncates toward zero,
  MOD has the dividend's sign and ``x MOD 0 = 0``), BOOL. Integers are widened to LREAL
  implicitly; LREAL to an integer needs a conversion function.
* Statements: assignment (also chained, to variables, fields and array elements), IF /
  ELSIF / ELSE, FOR ... TO ... [BY ...] (bounds inclusive and evaluated once; the control
  variable ends one step past the last value, and may not be assigned in the loop), WHILE,
  RETURN and function-call statements.
* Expressions: ``+ - * / MOD``, unary ``-``, ``NOT AND OR XOR`` (bitwise on integers;
  both operands always evaluated), ``= <> < <= > >=``, literals and calls with positional
  or named arguments. LREAL ``/`` follows IEEE (``x / 0.0`` is +-inf or nan); comparisons
  with NaN are false except ``<>``.
* Standard functions ABS SQRT EXP LN EXPT MIN MAX LIMIT SEL TRUNC LREAL_TO_DINT
  LREAL_TO_INT DINT_TO_LREAL INT_TO_LREAL DINT_TO_INT INT_TO_DINT. SQRT, EXP, LN and EXPT
  give IEEE results (inf, nan) where Python's ``math`` raises; MIN and MAX are Python's
  ``min`` and ``max`` (with NaN the first argument wins); ``LIMIT(mn, x, mx)`` is
  ``MIN(MAX(x, mn), mx)``. LREAL_TO_DINT and LREAL_TO_INT round half away from zero, TRUNC
  toward zero; they and DINT_TO_INT raise :class:`~dtaas.errors.SimulationError` for a
  non-finite or out-of-range value, as array indices out of bounds do.

Names are case-insensitive. With ``count_ops=True`` the instance counts executed operations
(see :attr:`StInstance.ops`) in a separately compiled variant, so the plain one stays fast.

blark's Earley parser needs time growing with about the square of a list's length on an
ARRAY's initial list (0.7 s for 40 elements): a list of more than :data:`LIFT_BEYOND`
elements is therefore cut to its first :data:`LIFT_KEEP` before blark parses the text, and
the rest is read here, each element against the IEC literal syntax (a decimal integer, or a
real with digits on both sides of the point and an optional exponent: nothing else, such a
list holds plain numbers only) and the array's element type.
"""

from __future__ import annotations

import functools
import linecache
import math
import operator
import re
import struct
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from ..errors import InputError, SimulationError

_REALS = ("LREAL", "REAL")
_INTS = ("DINT", "INT")
_NUMBERS = _REALS + _INTS
_SCALARS = _NUMBERS + ("BOOL",)
_DEFAULT = {"LREAL": 0.0, "REAL": 0.0, "DINT": 0, "INT": 0, "BOOL": False}
_DINT = (-2**31, 2**31 - 1)
_INT = (-2**15, 2**15 - 1)
_NAME = re.compile(r"\w+")
LIFT_BEYOND = 16        # initial lists longer than this are read here, not by blark
LIFT_KEEP = 4           # ... after blark has parsed their first elements
_LIST = re.compile(r":=(\s*)\[([^\[\]()'\";]*)\]")
_COMMENT = re.compile(r"\(\*.*?\*\)|//[^\n]*", re.S)
_INT_LITERAL = re.compile(r"[+-]?\d+")
_REAL_LITERAL = re.compile(r"[+-]?\d+\.\d+(?:[eE][+-]?\d+)?")

# --- the run-time helpers the generated code calls ---------------------------------------


def _f32(x: float) -> float:
    """``x`` rounded to IEEE single precision (REAL), overflowing to +-inf."""
    try:
        return struct.unpack("f", struct.pack("f", x))[0]
    except OverflowError:
        return math.copysign(math.inf, x)


def _fdiv(a: float, b: float) -> float:
    """IEEE division: ``x / 0`` is +-inf, ``0 / 0`` and ``nan / 0`` are nan."""
    try:
        return a / b
    except ZeroDivisionError:
        if math.isnan(a) or a == 0:
            return math.nan
        return math.copysign(math.inf, math.copysign(1.0, a) * math.copysign(1.0, b))


def _idiv(a: int, b: int) -> int:
    """Integer division truncating toward zero."""
    if b == 0:
        raise SimulationError("integer division by zero")
    q = abs(a) // abs(b)
    return q if (a < 0) == (b < 0) else -q


def _imod(a: int, b: int) -> int:
    """IEC MOD: ``a - (a / b) * b`` with truncating division, and 0 when ``b = 0``."""
    return a - _idiv(a, b) * b if b else 0


def _exp(x: float) -> float:
    try:
        return math.exp(x)
    except OverflowError:
        return math.inf


def _sqrt(x: float) -> float:
    try:
        return math.sqrt(x)
    except ValueError:
        return math.nan


def _ln(x: float) -> float:
    try:
        return math.log(x)
    except ValueError:
        return -math.inf if x == 0 else math.nan


def _expt(a: float, b: float) -> float:
    """C ``pow``: like ``math.pow`` but inf or nan where that raises."""
    try:
        return math.pow(a, b)
    except OverflowError:
        return -math.inf if a < 0 and b % 2 == 1 else math.inf
    except ValueError:
        if a == 0:   # pole: pow(+-0, y < 0)
            return math.copysign(math.inf, a) if b % 2 == 1 else math.inf
        return math.nan   # negative base, non-integer exponent


def _limit(mn, x, mx):
    return min(max(x, mn), mx)


def _real_to_int(name: str, bounds: tuple[int, int], rounded: bool):
    """The conversion ``name``: to the nearest integer (ties away from zero) or truncated."""
    lo, hi = bounds

    def convert(x: float) -> int:
        if not math.isfinite(x):
            raise SimulationError(f"{name}({x}): not a finite number")
        n = math.trunc(x)
        if rounded and abs(x - n) >= 0.5:
            n += 1 if x > 0 else -1
        if not lo <= n <= hi:
            raise SimulationError(f"{name}({x!r}): outside {lo}..{hi}")
        return n
    return convert


def _dint_to_int(n: int) -> int:
    if not _INT[0] <= n <= _INT[1]:
        raise SimulationError(f"DINT_TO_INT({n}): outside {_INT[0]}..{_INT[1]}")
    return n


def _oob(k: int, lo: int, hi: int, where: str):
    raise SimulationError(f"{where}: index {k} outside {lo}..{hi}")


def _steps(start: int, stop: int, step: int) -> range:
    """The values of ``FOR i := start TO stop BY step`` (a step known only at run time)."""
    if step == 0:
        raise SimulationError("FOR ... BY 0 never ends")
    return range(start, stop + (1 if step > 0 else -1), step)


_HELPERS = {
    "_INF": math.inf, "_NAN": math.nan, "_f32": _f32, "_fdiv": _fdiv, "_idiv": _idiv,
    "_imod": _imod, "_exp": _exp, "_sqrt": _sqrt, "_ln": _ln, "_expt": _expt,
    "_limit": _limit, "_dint_to_int": _dint_to_int, "_oob": _oob, "_steps": _steps,
    "_trunc": _real_to_int("TRUNC", _DINT, False),
    "_lreal_to_dint": _real_to_int("LREAL_TO_DINT", _DINT, True),
    "_lreal_to_int": _real_to_int("LREAL_TO_INT", _INT, True),
}

# name: (arity, None for two or more; argument kinds; result type, None for the arguments'
# common type; the Python form)
_STD = {
    "ABS": (1, "num", None, "abs({0})"),
    "SQRT": (1, "real", "LREAL", "_sqrt({0})"),
    "EXP": (1, "real", "LREAL", "_exp({0})"),
    "LN": (1, "real", "LREAL", "_ln({0})"),
    "EXPT": (2, "real", "LREAL", "_expt({0}, {1})"),
    "MIN": (None, "num", None, "min({all})"),
    "MAX": (None, "num", None, "max({all})"),
    "LIMIT": (3, "num", None, "_limit({0}, {1}, {2})"),
    "SEL": (3, "sel", None, "({1}, {2})[{0}]"),
    "TRUNC": (1, "real", "DINT", "_trunc({0})"),
    "LREAL_TO_DINT": (1, "real", "DINT", "_lreal_to_dint({0})"),
    "LREAL_TO_INT": (1, "real", "INT", "_lreal_to_int({0})"),
    "DINT_TO_LREAL": (1, "int", "LREAL", "float({0})"),
    "INT_TO_LREAL": (1, "int", "LREAL", "float({0})"),
    "DINT_TO_INT": (1, "int", "INT", "_dint_to_int({0})"),
    "INT_TO_DINT": (1, "int", "DINT", "({0})"),
}
_COMPARE = {"=": "==", "<>": "!=", "<": "<", "<=": "<=", ">": ">", ">=": ">="}
_LOGIC = {"AND": "&", "OR": "|", "XOR": "^"}
_CONVERT = {"LREAL": float, "REAL": lambda v: _f32(float(v)), "DINT": operator.index,
            "INT": operator.index, "BOOL": bool}

# --- the compiler ------------------------------------------------------------------------


@dataclass(frozen=True)
class _Array:
    elem: str
    lo: int
    hi: int


@dataclass(eq=False)
class _Struct:
    name: str
    fields: dict[str, _Var] = field(default_factory=dict)
    fn: str = ""


@dataclass(frozen=True, eq=False)
class _Block:
    """The type of a FUNCTION_BLOCK instance."""
    pou: _Pou


@dataclass(frozen=True)
class _Initial:
    """An ARRAY's initial list, held in the generated module's namespace as ``name``."""
    name: str
    values: tuple


@dataclass
class _Var:
    name: str        # as declared
    type: Any        # a scalar type name, an _Array or a _Struct
    kind: str        # input output inout var temp const result field
    init: Any        # a scalar's initial value (a constant's value), an array's _Initial


@dataclass
class _Pou:
    name: str
    is_block: bool                             # a FUNCTION_BLOCK or a PROGRAM
    node: Any                                  # the blark Function, FunctionBlock or Program
    vars: dict[str, _Var] = field(default_factory=dict)
    params: list[str] = field(default_factory=list)   # a FUNCTION's inputs and in-outs
    ret: str | None = None
    is_program: bool = False
    fn: str = ""

    @property
    def key(self) -> str:
        return self.name.lower()


class _Expr(NamedTuple):
    code: str
    type: Any
    const: Any = None    # the value of a literal or constant


def _tname(typ) -> str:
    if isinstance(typ, _Array):
        return f"ARRAY[{typ.lo}..{typ.hi}] OF {typ.elem}"
    if isinstance(typ, _Block):
        return typ.pou.name
    return typ.name if isinstance(typ, _Struct) else typ


def _lit(value) -> str:
    """``value`` as Python source."""
    if isinstance(value, float) and not math.isfinite(value):
        return "_NAN" if math.isnan(value) else ("_INF" if value > 0 else "(-_INF)")
    text = repr(value)
    return f"({text})" if text.startswith("-") else text


def _init_code(typ, value) -> str:
    """A new value of ``typ`` (a scalar's being ``value``)."""
    if isinstance(typ, _Struct):
        return f"S_{typ.name.lower()}()"
    if isinstance(typ, _Block):
        return f"FB_{typ.pou.key}()"
    if isinstance(typ, _Array):
        if isinstance(value, _Initial):
            return f"list({value.name})"
        return f"[{_lit(_DEFAULT[typ.elem])}] * {typ.hi - typ.lo + 1}"
    return _lit(value)


def _copy_code(typ, code: str) -> str:
    if isinstance(typ, _Struct):
        return f"{code}._copy()"
    return f"{code}[:]" if isinstance(typ, _Array) else code


def _line(node) -> int | None:
    return getattr(getattr(node, "meta", None), "line", None)


def _kind(node) -> str:
    return type(node).__name__


def _first_line(node) -> str:
    return str(node).strip().splitlines()[0]


class _Compiler:
    """Turns blark's tree into the lines of one Python module."""

    def __init__(self, fn: str):
        from blark.transform import VariableAttributes
        self.constant_flag = VariableAttributes.constant
        self.fn = fn
        self.structs: dict[str, _Struct] = {}
        self.pous: dict[str, _Pou] = {}
        self.lines: list[tuple[int, str, str | None]] = []
        self.initials: dict[str, tuple] = {}      # the arrays' initial lists, by name
        self.lifted: dict[int, list[str]] = {}    # the file's long lists, by line

    def fail(self, message: str, line: int | None):
        raise InputError(f"{self.fn}:{line}: {message}" if line else f"{self.fn}: {message}")

    def emit(self, depth: int, text: str):
        self.lines.append((depth, text, None))

    def compile(self, files) -> list[tuple[int, str, str | None]]:
        """The module's lines: (indent, text, None or the only variant, "plain" or "count")
        of the parsed ``files``: (name, blark tree, long lists cut out by line) each."""
        structs, lifted = [], {}
        for fn, tree, lists in files:
            self.fn = fn
            lifted[fn] = dict(lists)
            for item in tree.items:
                decl = getattr(item, "declaration", None)
                if _kind(item) == "DataTypeDeclaration" and \
                        _kind(decl) == "StructureTypeDeclaration" and decl.extends is None:
                    self.unique(str(decl.name), _line(item))
                    self.structs[str(decl.name).lower()] = _Struct(str(decl.name), fn=fn)
                    structs.append(decl)
                elif _kind(item) in ("Function", "FunctionBlock", "Program"):
                    self.unique(str(item.name), _line(item))
                    pou = _Pou(str(item.name), _kind(item) != "Function", item,
                               is_program=_kind(item) == "Program", fn=fn)
                    self.pous[pou.key] = pou
                else:
                    self.fail(f"unsupported: {_first_line(item)}", _line(item))
        for decl in structs:
            struct = self.structs[str(decl.name).lower()]
            self.fn, self.lifted = struct.fn, lifted[struct.fn]
            self.struct(struct, decl)
        for pou in self.pous.values():
            self.fn, self.lifted = pou.fn, lifted[pou.fn]
            self.declare(pou)
        for fn, lists in lifted.items():
            if lists:
                self.fn = fn
                self.fail("an initial list not in an ARRAY declaration", min(lists))
        self.no_recursive_instances()
        for pou in self.pous.values():
            self.fn = pou.fn
            (self.block if pou.is_block else self.function)(pou)
        return self.lines

    def no_recursive_instances(self):
        """No FUNCTION_BLOCK holds an instance of itself, directly or through others."""
        def visit(pou: _Pou, path: tuple[str, ...]):
            for var in pou.vars.values():
                if isinstance(var.type, _Block):
                    inner = var.type.pou
                    if inner.key in path or inner is pou:
                        self.fn = pou.fn
                        self.fail(f"{pou.name} holds an instance of {inner.name}, which holds "
                                  f"{pou.name}", _line(pou.node))
                    visit(inner, path + (pou.key,))
        for pou in self.pous.values():
            if pou.is_block:
                visit(pou, ())

    def unique(self, name: str, line: int | None):
        if name.lower() in self.structs or name.lower() in self.pous:
            self.fail(f"'{name}' is declared twice", line)

    # declarations

    def struct(self, struct: _Struct, decl):
        if not decl.declarations:
            self.fail(f"STRUCT {struct.name} has no fields", _line(decl))
        for element in decl.declarations:
            self.variables(element, struct.fields, "field", {})
        key, attrs = struct.name.lower(), tuple(f"v_{k}" for k in struct.fields)
        self.emit(0, f"class S_{key}:")
        self.emit(1, f"__slots__ = {attrs!r}")
        self.emit(1, "def __init__(self):")
        for k, f in struct.fields.items():
            self.emit(2, f"self.v_{k} = {_init_code(f.type, f.init)}")
        self.emit(1, "def _copy(self):")
        self.emit(2, f"new = S_{key}.__new__(S_{key})")
        for k, f in struct.fields.items():
            self.emit(2, f"new.v_{k} = {_copy_code(f.type, 'self.v_' + k)}")
        self.emit(2, "return new")

    def declare(self, pou: _Pou):
        """Fills ``pou.vars`` (and a FUNCTION's parameters and result) from its VAR blocks."""
        for block in pou.node.declarations:
            kind = self.block_kind(block, pou.is_block)
            for item in block.items:
                added = self.variables(item, pou.vars, kind, pou.vars)
                if kind in ("input", "inout") and not pou.is_block:
                    pou.params += added
        if not pou.is_block:
            line = _line(pou.node)
            if pou.node.return_type is None:
                self.fail(f"FUNCTION {pou.name} needs a return type", line)
            pou.ret = self.type_of(pou.node.return_type, line)
            if pou.ret not in _SCALARS or pou.key in pou.vars:
                self.fail(f"FUNCTION {pou.name}: the result must be a scalar named "
                          "only by the function", line)
            pou.vars[pou.key] = _Var(pou.name, pou.ret, "result", _DEFAULT[pou.ret])

    def block_kind(self, block, is_block: bool) -> str:
        local = "var" if is_block else "temp"
        kind = {"InputDeclarations": "input",
                "OutputDeclarations": "output" if is_block else None,
                "InputOutputDeclarations": None if is_block else "inout",
                "VariableDeclarations": local, "FunctionVariableDeclarations": local,
                }.get(_kind(block))
        if kind is None:
            self.fail(f"{block.block_header} is not supported in a "
                      f"{'FUNCTION_BLOCK' if is_block else 'FUNCTION'}", _line(block))
        if kind in ("var", "temp") and block.attrs and self.constant_flag in block.attrs:
            return "const"
        return kind

    def variables(self, item, into: dict[str, _Var], kind: str, scope) -> list[str]:
        """Declares the names of one declaration line into ``into``; returns their keys."""
        line = _line(item)
        if _kind(item) not in ("VariableOneInitDeclaration", "ArrayVariableInitDeclaration",
                               "StructureElementDeclaration"):
            self.fail(f"unsupported declaration: {_first_line(item)}", line)
        typ, value = self.decl_type(item.init, scope, line)
        if kind == "inout" and typ in _SCALARS:
            self.fail("a VAR_IN_OUT must be a STRUCT or an ARRAY", line)
        if kind == "const" and typ not in _SCALARS:
            self.fail("a constant must be a scalar", line)
        if isinstance(typ, _Block) and kind != "var":
            self.fail(f"an instance of {typ.pou.name} can only be a VAR of a FUNCTION_BLOCK "
                      "or a PROGRAM", line)
        keys = []
        for declared in item.variables:
            name = str(declared.variable.name)
            if declared.location is not None or name.lower() in into:
                self.fail(f"'{name}' is declared twice or has a location", line)
            into[name.lower()] = _Var(name, typ, kind, value)
            keys.append(name.lower())
        return keys

    def decl_type(self, init, scope, line):
        """The type and (scalar) initial value a declaration's ``init`` gives."""
        if _kind(init) == "ArrayTypeInitialization":
            spec = init.spec
            ranges = spec.subranges
            if init.indirection or len(ranges) != 1 or \
                    _kind(ranges[0]) != "PartialSubrange":
                self.fail("only ARRAY[lo..hi] OF <scalar> is supported", line)
            elem = self.type_named(getattr(spec.type, "type_name", spec.type), line)
            if elem not in _SCALARS:
                self.fail("only arrays of LREAL, REAL, DINT, INT or BOOL are supported", line)
            lo, hi = (self.constant(x, scope, line, "DINT")
                      for x in (ranges[0].start, ranges[0].stop))
            if hi < lo:
                self.fail(f"empty array bounds {lo}..{hi}", line)
            array = _Array(elem, lo, hi)
            if init.value is None:
                if line in self.lifted:
                    self.fail("an initial list not in an ARRAY declaration", line)
                return array, None
            return array, self.initial_list(init.value, array, scope, line)
        if _kind(init) != "TypeInitialization":
            self.fail(f"unsupported declaration: {init}", line)
        typ = self.type_of(init.spec, line)
        if typ not in _SCALARS:
            if init.value is not None:
                what = "STRUCT" if isinstance(typ, _Struct) else "FUNCTION_BLOCK instance"
                self.fail(f"initial values of a {what} are not supported", line)
            return typ, None
        if init.value is None:
            return typ, _DEFAULT[typ]
        return typ, self.constant(init.value, scope, line, typ)

    def initial_list(self, value, array: _Array, scope, line) -> _Initial:
        """The initial list of ``array`` (blark's ArrayInitialization, and the elements cut
        out of a long one on this line), padded with the element type's default."""
        if _kind(value) != "ArrayInitialization":
            self.fail("an ARRAY's initial value must be a list [...]", line)

        def flat(node, top: bool) -> list:
            if node.brackets and not top:
                self.fail("nested initial lists: only one-dimensional ARRAYs are supported",
                          line)
            out = []
            for e in node.elements:
                count = 1 if e.count is None else self.constant(e.count, scope, line, "DINT")
                if count < 1:
                    self.fail(f"a repetition count must be positive, not {count}", line)
                inner = e.element
                values = flat(inner, False) if _kind(inner) == "ArrayInitialization" else \
                    [self.constant(inner, scope, line, array.elem)]
                out += values * count
            return out

        values = flat(value, True)
        for text in self.lifted.pop(line, ()):
            if array.elem in _INTS and _INT_LITERAL.fullmatch(text):
                values.append(int(text))
            elif array.elem in _REALS and (_REAL_LITERAL.fullmatch(text)
                                           or _INT_LITERAL.fullmatch(text)):
                values.append(_CONVERT[array.elem](float(text)))
            else:
                self.fail(f"'{text}' in the initial list is not a literal of {array.elem}",
                          line)
        size = array.hi - array.lo + 1
        if len(values) > size:
            self.fail(f"{len(values)} initial values for {size} elements", line)
        values += [_DEFAULT[array.elem]] * (size - len(values))
        if array.elem in _INTS:
            bounds = _INT if array.elem == "INT" else _DINT
            if not all(bounds[0] <= v <= bounds[1] for v in values):
                self.fail(f"an initial value is outside the range of {array.elem}", line)
        name = f"_init{len(self.initials)}"
        self.initials[name] = tuple(values)
        return _Initial(name, self.initials[name])

    def type_of(self, spec, line):
        if _kind(spec) == "IndirectSimpleSpecification":
            if spec.indirection is not None or spec.init_parameters:
                self.fail("pointers and references are not supported", line)
            spec = spec.type
        return self.type_named(spec.type, line)

    def type_named(self, token, line):
        name = str(token)
        if name.upper() in _SCALARS:
            return name.upper()
        pou = self.pous.get(name.lower())
        if pou is not None and pou.is_block and not pou.is_program:
            return _Block(pou)
        if name.lower() not in self.structs:
            self.fail(f"unsupported type '{name}' (LREAL, REAL, DINT, INT, BOOL and the "
                      "STRUCTs and FUNCTION_BLOCKs declared here are)", line)
        return self.structs[name.lower()]

    def constant(self, node, scope, line, typ):
        """The value of the constant expression ``node`` as a ``typ``."""
        body = _Body(self, scope, None, 0, const_only=True)
        body.line = line
        return eval(body.coerce(body.expr(node), typ, "a constant"), dict(_HELPERS))

    # code

    def function(self, pou: _Pou):
        body = _Body(self, pou.vars, pou, 1)
        body.block(pou.node.body, indent=False)
        self.emit(0, f"def fn_{pou.key}({', '.join('v_' + k for k in pou.params)}):")
        for k, v in pou.vars.items():
            if v.kind == "input" and v.type not in _SCALARS:
                self.emit(1, f"v_{k} = {_copy_code(v.type, 'v_' + k)}")
            elif v.kind in ("temp", "result"):
                self.emit(1, f"v_{k} = {_init_code(v.type, v.init)}")
        self.lines += body.lines
        self.emit(1, f"return v_{pou.key}")

    def block(self, pou: _Pou):
        body = _Body(self, pou.vars, pou, 3)
        body.block(pou.node.body, indent=False)
        state = [k for k, v in pou.vars.items() if v.kind != "const"]
        self.emit(0, f"class FB_{pou.key}:")
        self.emit(1, f"__slots__ = {tuple('v_' + k for k in state)!r}")
        self.emit(1, "def __init__(self):")
        for k in state:
            self.emit(2, f"self.v_{k} = {_init_code(pou.vars[k].type, pou.vars[k].init)}")
        if not state:
            self.emit(2, "pass")
        self.emit(1, "def _run(self):")
        for k in state:
            if k in body.used or k in body.assigned:
                self.emit(2, f"v_{k} = self.v_{k}")
        self.emit(2, "try:")
        self.lines += body.lines
        self.emit(2, "finally:")
        stored = [k for k in state if k in body.assigned]
        for k in stored:
            self.emit(3, f"self.v_{k} = v_{k}")
        if not stored:
            self.emit(3, "pass")


class _Body:
    """Compiles statements and expressions of one POU against its variables ``vars``."""

    def __init__(self, comp: _Compiler, vars: dict[str, _Var], pou: _Pou | None,
                 depth: int, const_only: bool = False):
        self.comp, self.vars, self.pou, self.depth = comp, vars, pou, depth
        self.const_only = const_only
        self.lines: list[tuple[int, str, str | None]] = []
        self.pending: Counter = Counter()   # operations of the code compiled but not counted
        self.used: set[str] = set()
        self.assigned: set[str] = set()
        self.loops: set[str] = set()        # the control variables of the enclosing FORs
        self.temps = 0
        self.line: int | None = None

    def fail(self, message: str):
        self.comp.fail(message, self.line)

    def emit(self, text: str, variant: str | None = None):
        self.lines.append((self.depth, text, variant))

    def temp(self) -> str:
        self.temps += 1
        return f"_t{self.temps}"

    def counts(self, **extra: str) -> dict[str, str]:
        """The pending operation counts (and ``extra``), as code; then none pend."""
        items = {k: str(n) for k, n in sorted(self.pending.items())} | extra
        self.pending.clear()
        return items

    def count_line(self, **extra: str):
        counts = self.counts(**extra)
        if counts:
            self.emit("; ".join(f"_ops[{k!r}] += {n}" for k, n in counts.items()), "count")

    def branch(self, keyword: str, cond: str, **extra: str):
        """``keyword cond:``, counting the condition's operations each time it is tested."""
        counts = self.counts(**extra)
        if counts:
            update = ", ".join(f"{k!r}: {n}" for k, n in counts.items())
            self.emit(f"{keyword} {cond}:", "plain")
            self.emit(f"{keyword} _ops.update({{{update}}}) or {cond}:", "count")
        else:
            self.emit(f"{keyword} {cond}:")

    # statements

    def block(self, statements, indent: bool = True):
        self.depth += indent
        items = statements.statements if statements is not None else []
        for node in items:
            self.line = _line(node) or self.line
            handler = getattr(self, "_s_" + _kind(node), None)
            if handler is None:
                self.fail(f"unsupported statement: {_first_line(node)}")
            handler(node)
        if not items:
            self.emit("pass")
        self.depth -= indent

    def _s_AssignmentStatement(self, node):
        value = self.expr(node.expression)
        targets = [self.target(v) for v in node.variables]
        self.count_line()
        for code, typ in reversed(targets):   # a := b := c is b := c; a := b
            self.emit(f"{code} = {self.coerce(value, typ, 'the assignment')}")
            value = _Expr(code, typ)

    def _s_FunctionCallStatement(self, node):
        instance = self.instance_of(node)
        if instance is not None:
            self.instance_call(node, *instance)
            return
        code = self.call(node).code
        self.count_line()
        self.emit(code)

    def instance_of(self, node) -> tuple[str, _Var] | None:
        """The key and variable of the FUNCTION_BLOCK instance ``node`` calls, if it does."""
        if _kind(node.name) != "SimpleVariable" or node.dereferenced:
            return None
        var = self.vars.get(str(node.name.name).lower())
        if var is None or not isinstance(var.type, _Block):
            return None
        return str(node.name.name).lower(), var

    def instance_call(self, node, key: str, var: _Var):
        """``fb(x := a, y := b);``: the inputs set in order, then the block's body run."""
        pou = var.type.pou
        self.used.add(key)
        given = []
        for p in node.parameters:
            if _kind(p) != "InputParameterAssignment" or p.name is None or p.value is None:
                self.fail(f"{var.name}: give the inputs of a FUNCTION_BLOCK by name "
                          f"(input := value), not '{p}'")
            name = str(p.name.name)
            target = pou.vars.get(name.lower())
            if target is None or target.kind != "input" or target.type not in _SCALARS:
                self.fail(f"{pou.name} has no scalar VAR_INPUT '{name}'")
            if name.lower() in (k for k, _ in given):
                self.fail(f"{var.name}: the input '{name}' is given twice")
            given.append((name.lower(), self.coerce(self.expr(p.value), target.type,
                                                    f"input {target.name} of {var.name}")))
        self.pending["call"] += 1
        self.count_line()
        for name, code in given:
            self.emit(f"v_{key}.v_{name} = {code}")
        self.emit(f"v_{key}._run()")

    def _s_ReturnStatement(self, node):
        self.emit("return" if self.pou.is_block else f"return v_{self.pou.key}")

    def _s_IfStatement(self, node):
        self.branch("if", self.condition(node.if_expression))
        self.block(node.statements)
        for clause in node.else_ifs:
            self.line = _line(clause) or self.line
            self.branch("elif", self.condition(clause.if_expression))
            self.block(clause.statements)
        if node.else_clause is not None:
            self.emit("else:")
            self.block(node.else_clause.statements)

    def _s_WhileStatement(self, node):
        self.branch("while", self.condition(node.expression), loop="1")
        self.block(node.statements)

    def _s_ForStatement(self, node):
        if _kind(node.control) != "SimpleVariable":
            self.fail("a FOR control variable must be a plain variable")
        ctl, typ = self.target(node.control)
        if typ not in _INTS:
            self.fail(f"a FOR control variable must be DINT or INT, not {_tname(typ)}")
        start, stop = self.integer(node.from_), self.integer(node.to)
        step = self.integer(node.step) if node.step is not None else _Expr("1", "DINT", 1)
        values = self.temp()
        if step.const is None:
            self.emit(f"{values} = _steps({start.code}, {stop.code}, {step.code})")
        elif step.const == 0:
            self.fail("FOR ... BY 0 never ends")
        else:
            end = f"{stop.code} + 1" if step.const > 0 else f"{stop.code} - 1"
            by = "" if step.const == 1 else f", {step.code}"
            self.emit(f"{values} = range({start.code}, {end}{by})")
        self.count_line(loop=f"len({values}) + 1")
        self.emit(f"for {ctl} in {values}:")
        key = str(node.control.name).lower()
        self.loops.add(key)
        self.block(node.statements)
        self.loops.discard(key)
        self.emit(f"{ctl} = {values}.start + len({values}) * {values}.step")

    # variables

    def lookup(self, name) -> tuple[str, _Var]:
        key = str(name).lower()
        var = self.vars.get(key)
        if var is None:
            self.fail(f"unknown variable '{name}'")
        if self.const_only and var.kind != "const":
            self.fail(f"'{name}' is not a constant (initial values and bounds must be)")
        return key, var

    def target(self, node) -> tuple[str, Any]:
        """The Python target of an assignment to ``node``, and its type."""
        if _kind(node) == "MultiElementVariable":
            code, typ, writable = self.access(node)
            if not writable:
                self.fail(f"cannot assign {node}: of an instance only the inputs can be "
                          "assigned from outside")
        elif _kind(node) == "SimpleVariable":
            key, var = self.lookup(node.name)
            if var.kind == "const":
                self.fail(f"cannot assign the constant '{var.name}'")
            if key in self.loops:
                self.fail(f"cannot assign the FOR control variable '{var.name}' in its loop")
            self.assigned.add(key)
            code, typ = f"v_{key}", var.type
        else:
            self.fail(f"cannot assign to {node}")
        if typ not in _SCALARS:
            self.fail(f"assigning a whole {_tname(typ)} is not supported; assign elements")
        return code, typ

    def access(self, node) -> tuple[str, Any, bool]:
        """Code and type of a field or element access such as ``st.centres[o + 1]`` or
        ``fb.st.nodes``, and whether it may be assigned (not through an instance's outputs
        or VARs)."""
        key, var = self.lookup(node.name.name)
        if var.kind == "const" or node.dereferenced:
            self.fail(f"'{var.name}' is not a STRUCT, an ARRAY or an instance")
        self.used.add(key)
        code, typ, label, writable = f"v_{key}", var.type, var.name, True
        for element in node.elements:
            if element.dereferenced:
                self.fail("pointers are not supported")
            if _kind(element) == "FieldSelector":
                name = str(element.field.name)
                if isinstance(typ, _Block):
                    found = typ.pou.vars.get(name.lower())
                    if found is not None and found.kind not in ("input", "output", "var"):
                        found = None
                    writable = writable and found is not None and found.kind == "input"
                else:
                    found = typ.fields.get(name.lower()) if isinstance(typ, _Struct) else None
                if found is None:
                    self.fail(f"{label} has no field '{name}'")
                code, typ, label = f"{code}.v_{name.lower()}", found.type, f"{label}.{name}"
            else:
                if not isinstance(typ, _Array) or len(element.subscripts) != 1:
                    self.fail(f"{label} is not a one-dimensional ARRAY")
                code = self.index(code, typ, self.integer(element.subscripts[0]), label)
                typ, label = typ.elem, f"{label}[]"
        return code, typ, writable

    def index(self, code: str, array: _Array, idx: _Expr, label: str) -> str:
        """``code[idx]`` with ST bounds checked (a Python list would take -1 silently)."""
        self.pending["index"] += 1
        lo, hi = array.lo, array.hi
        if idx.const is not None:
            if not lo <= idx.const <= hi:
                self.fail(f"{label}[{idx.const}] is outside {lo}..{hi}")
            return f"{code}[{idx.const - lo}]"
        if _NAME.fullmatch(idx.code):
            k = tested = idx.code
        else:
            k = self.temp()
            tested = f"({k} := {idx.code})"
        where = f"{self.comp.fn}:{self.line}: {label}"
        position = k if lo == 0 else f"{k} - {lo}"
        return f"{code}[{position} if {lo} <= {tested} <= {hi} else _oob({k}, {lo}, {hi}, " \
               f"{where!r})]"

    # expressions

    def expr(self, node) -> _Expr:
        handler = getattr(self, "_e_" + _kind(node), None)
        if handler is None:
            self.fail(f"unsupported expression: {node}")
        return handler(node)

    def integer(self, node) -> _Expr:
        e = self.expr(node)
        if e.type not in _INTS:
            self.fail(f"'{node}' must be DINT or INT, not {_tname(e.type)}")
        return e

    def condition(self, node) -> str:
        e = self.expr(node)
        if e.type != "BOOL":
            self.fail(f"the condition '{node}' must be BOOL, not {_tname(e.type)}")
        return e.code

    def coerce(self, e: _Expr, typ, what: str) -> str:
        """Code of ``e`` stored as a ``typ``: integers widen to reals, REAL is rounded."""
        if e.type == typ and typ != "REAL" or typ == "LREAL" and e.type == "REAL":
            return e.code
        if typ in _REALS and e.type in _NUMBERS:
            if e.const is not None:
                value = float(e.const)
                return _lit(_f32(value) if typ == "REAL" else value)
            return f"_f32({e.code})" if typ == "REAL" else f"float({e.code})"
        if typ in _INTS and e.type in _INTS:
            return e.code
        hint = " (convert with LREAL_TO_DINT or TRUNC)" if e.type in _REALS else ""
        self.fail(f"{what}: cannot use {_tname(e.type)} as {_tname(typ)}{hint}")

    def literal(self, value, typ) -> _Expr:
        return _Expr(_lit(value), typ, value)

    def _e_Integer(self, node):
        typ = str(node.type_name).upper() if node.type_name else "DINT"
        value = int(str(node.value).replace("_", ""), node.base)
        if typ not in _NUMBERS:
            self.fail(f"unsupported literal {node}")
        return self.literal(float(value) if typ in _REALS else value, typ)

    _e_HexInteger = _e_OctalInteger = _e_BinaryInteger = _e_Integer

    def _e_Real(self, node):
        typ = str(node.type_name).upper() if node.type_name else "LREAL"
        value = float(str(node.value).replace("_", ""))
        if typ not in _REALS:
            self.fail(f"unsupported literal {node}")
        return self.literal(_f32(value) if typ == "REAL" else value, typ)

    def _e_Boolean(self, node):
        return self.literal(str(node.value).upper() in ("TRUE", "1"), "BOOL")

    def _e_ParenthesizedExpression(self, node):
        return self.expr(node.expr)

    def _e_SimpleVariable(self, node):
        key, var = self.lookup(node.name)
        if var.kind == "const":
            return self.literal(var.init, var.type)
        if isinstance(var.type, _Block):
            self.fail(f"'{var.name}' is a FUNCTION_BLOCK instance; read its outputs "
                      f"({var.name}.output)")
        self.used.add(key)
        return _Expr(f"v_{key}", var.type)

    def _e_MultiElementVariable(self, node):
        code, typ, _ = self.access(node)
        if isinstance(typ, _Block):
            self.fail(f"'{node}' is a FUNCTION_BLOCK instance; read its outputs")
        return _Expr(code, typ)

    def _e_UnaryOperation(self, node):
        op, e = str(node.op).upper(), self.expr(node.expr)
        if op == "-" and e.type in _NUMBERS:
            if e.const is not None:
                return self.literal(-e.const, e.type)
            self.pending["float" if e.type in _REALS else "int"] += 1
            return _Expr(f"(-{e.code})", e.type)
        if op == "NOT" and e.type in ("BOOL",) + _INTS:
            self.pending["bool"] += 1
            return _Expr(f"(not {e.code})" if e.type == "BOOL" else f"(~{e.code})", e.type)
        self.fail(f"cannot apply {op} to {_tname(e.type)}")

    def _e_BinaryOperation(self, node):
        op = str(node.op).upper()
        left, right = self.expr(node.left), self.expr(node.right)
        types = (left.type, right.type)
        a, b = left.code, right.code
        numbers = all(t in _NUMBERS for t in types)
        real = any(t in _REALS for t in types)
        if op in ("+", "-", "*", "/") and numbers or op == "MOD" and not real and numbers:
            self.pending["float" if real else "int"] += 1
            typ = "LREAL" if real else "DINT"
            if op == "MOD":
                return _Expr(f"_imod({a}, {b})", typ)
            if op != "/":
                return _Expr(f"({a} {op} {b})", typ)
            if not real:
                return _Expr(f"_idiv({a}, {b})", typ)
            if right.const:   # a non-zero literal divisor cannot raise
                return _Expr(f"({a} / {b})", typ)
            return _Expr(f"_fdiv({a}, {b})", typ)
        if op in _COMPARE and (numbers or types == ("BOOL", "BOOL")):
            self.pending["float" if real else "int" if numbers else "bool"] += 1
            return _Expr(f"({a} {_COMPARE[op]} {b})", "BOOL")
        if op in _LOGIC and (types == ("BOOL", "BOOL") or all(t in _INTS for t in types)):
            self.pending["bool"] += 1
            return _Expr(f"({a} {_LOGIC[op]} {b})", "BOOL" if types[0] == "BOOL" else "DINT")
        self.fail(f"cannot apply {op} to {_tname(left.type)} and {_tname(right.type)}")

    def _e_FunctionCall(self, node):
        return self.call(node)

    def call(self, node) -> _Expr:
        if _kind(node.name) != "SimpleVariable" or node.dereferenced:
            self.fail(f"unsupported call {_first_line(node)}")
        name = str(node.name.name)
        positional, named = [], {}
        for p in node.parameters:
            if _kind(p) != "InputParameterAssignment" or p.value is None:
                self.fail(f"{name}: unsupported argument '{p}'")
            if p.name is None and not named:
                positional.append(p.value)
            elif p.name is None or str(p.name.name).lower() in named:
                self.fail(f"{name}: positional argument after a named one, or a name twice")
            else:
                named[str(p.name.name).lower()] = p.value
        if name.upper() in _STD:
            if named:
                self.fail(f"{name}: pass the arguments of a standard function by position")
            return self.standard(name.upper(), [self.expr(a) for a in positional])
        return self.user_call(name, positional, named)

    def standard(self, name: str, args: list[_Expr]) -> _Expr:
        arity, kind, ret, form = _STD[name]
        if len(args) != arity if arity else len(args) < 2:
            self.fail(f"{name} takes {arity or 'at least 2'} arguments, not {len(args)}")
        types = [a.type for a in args]
        if kind == "real":
            wanted = ["LREAL"] * len(args)
        elif kind == "int":
            wanted = ["DINT" if t == "DINT" else "INT" for t in types]
        elif kind == "num":
            wanted = [self.common(name, types, numbers_only=True)] * len(args)
        else:
            wanted = ["BOOL"] + [self.common(name, types[1:], numbers_only=False)] * 2
        codes = [self.coerce(a, t, f"argument {i + 1} of {name}")
                 for i, (a, t) in enumerate(zip(args, wanted))]
        self.pending[name] += 1
        return _Expr(form.format(*codes, all=", ".join(codes)), ret or wanted[-1])

    def common(self, name: str, types: list, numbers_only: bool) -> str:
        """The type of arguments that must agree: LREAL if any is real, else DINT or INT."""
        if not numbers_only and all(t == "BOOL" for t in types):
            return "BOOL"
        if not all(t in _NUMBERS for t in types):
            self.fail(f"{name}: the arguments must be numbers "
                      f"{'' if numbers_only else 'or all BOOL '}(not "
                      f"{', '.join(map(_tname, types))})")
        if any(t in _REALS for t in types):
            return "LREAL"
        return "DINT" if "DINT" in types else "INT"

    def user_call(self, name: str, positional: list, named: dict) -> _Expr:
        pou = self.comp.pous.get(name.lower())
        var = self.vars.get(name.lower())
        if var is not None and isinstance(var.type, _Block):
            self.fail(f"the instance '{var.name}' is called as a statement, not in an "
                      "expression")
        if pou is None or pou.is_block:
            self.fail(f"unknown function '{name}'")
        if len(positional) > len(pou.params):
            self.fail(f"{pou.name} takes {len(pou.params)} arguments, not {len(positional)}")
        given = dict(zip(pou.params, positional))
        for key, value in named.items():
            if key not in pou.params or key in given:
                self.fail(f"{pou.name}: '{key}' is not a parameter or is given twice")
            given[key] = value
        codes = []
        for key in pou.params:
            prm = pou.vars[key]
            if key in given:
                what = f"argument {prm.name} of {pou.name}"
                codes.append(self.coerce(self.expr(given[key]), prm.type, what))
            elif prm.kind == "inout":
                self.fail(f"{pou.name}: the VAR_IN_OUT '{prm.name}' must be given")
            else:
                codes.append(_init_code(prm.type, prm.init))
        self.pending["call"] += 1
        return _Expr(f"fn_{pou.key}({', '.join(codes)})", pou.ret)


def _render(lines, count: bool) -> str:
    skip = "plain" if count else "count"
    return "".join("    " * depth + text + "\n" for depth, text, variant in lines
                   if variant != skip)


def lift_lists(text: str) -> tuple[str, dict[int, list[str]]]:
    """``text`` with every initial list of more than :data:`LIFT_BEYOND` elements outside
    comments cut to its first :data:`LIFT_KEEP` (line breaks kept, so lines keep their
    numbers), and the elements cut, by the line of their ``:=`` (the compiler accepts plain
    numeric literals only among them: never does such a list reach blark whole)."""
    comments = [m.span() for m in _COMMENT.finditer(text)]
    out, lifted, pos = [], {}, 0
    for m in _LIST.finditer(text):
        if any(a <= m.start() < b for a, b in comments):
            continue
        elements = [e.strip() for e in m.group(2).split(",")]
        if len(elements) <= LIFT_BEYOND:
            continue
        line = text.count("\n", 0, m.start()) + 1
        lifted[line] = elements[LIFT_KEEP:]
        out += [text[pos:m.start()], ":=", m.group(1), "[", ", ".join(elements[:LIFT_KEEP]),
                "]", "\n" * m.group(2).count("\n")]
        pos = m.end()
    return "".join(out) + text[pos:], lifted


def _parse(text: str, name: str):
    """blark's tree of ``text`` (its long initial lists cut out: :func:`lift_lists`) and the
    lists cut out, or an InputError naming where it does not parse."""
    try:
        from blark.parse import parse_source_code  # noqa: F401
    except ImportError:
        raise InputError("running Structured Text needs blark: install the 'export' extra: "
                         "pip install 'dtaas[export]'") from None
    tree, lifted, error = _parse_cached(_blank_comments(text))
    if error is not None:
        raise InputError(f"{name}: Structured Text does not parse at {error}")
    return tree, lifted


def _blank_comments(text: str) -> str:
    """``text`` with every comment made one space and its line breaks: the same tree, the
    same line numbers, and two texts that differ only in comments (an export's header)
    parsed once."""
    return _COMMENT.sub(lambda m: " " + "\n" * m.group(0).count("\n"), text)


@functools.lru_cache(maxsize=8)
def _parse_cached(text: str):
    """:func:`_parse` without the import check and the file's name: the same text is parsed
    once per process (blark takes seconds on an exported block; the compiler only reads the
    tree). (tree, lists cut out, None) or (None, None, where and why it does not parse)."""
    from blark.parse import parse_source_code
    text, lifted = lift_lists(text)
    result = parse_source_code(text)
    error = result.exception
    if error is not None:
        line, column = getattr(error, "line", -1), getattr(error, "column", -1)
        where = f"line {line}, column {column}" if line and line > 0 else "the end"
        detail = (str(error).strip().splitlines() or [type(error).__name__])[0]
        detail = re.sub(r"(, at line \d+ col \d+|\. Expected one of: *)$", "", detail)
        return None, None, f"{where}: {detail}"
    return result.transform(), lifted, None


# --- the public API ----------------------------------------------------------------------


class StProgram:
    """Parsed and compiled Structured Text; :meth:`block` instantiates its FUNCTION_BLOCKs.

    ``python`` is the generated Python source (without operation counting), for debugging.
    """

    def __init__(self, name: str, pous: dict[str, _Pou], lines,
                 initials: dict[str, tuple] | None = None):
        self.name = name
        self._pous = pous
        self._initials = dict(initials or {})
        self.python = _render(lines, count=False)
        filename = f"<{name} as Python>"
        linecache.cache[filename] = (len(self.python), None, self.python.splitlines(True),
                                     filename)
        self._plain = dict(_HELPERS, **self._initials)
        exec(compile(self.python, filename, "exec"), self._plain)   # noqa: S102 (our code)
        self._counting = compile(_render(lines, count=True), f"<{name} counting>", "exec")

    @classmethod
    def parse(cls, text: str, name: str = "<st>") -> StProgram:
        """Parses and compiles ``text``; ``name`` (a file name) prefixes error messages."""
        return cls.parse_files([(text, name)])

    @classmethod
    def parse_files(cls, files) -> StProgram:
        """Parses the ``(text, name)`` pairs each on its own (a text parsed before in this
        process is not parsed again) and compiles them together, as one project: a block
        of one file may declare an instance of another's."""
        files = list(files)
        compiler = _Compiler(files[0][1])
        lines = compiler.compile([(name, *_parse(text, name)) for text, name in files])
        return cls(" + ".join(name for _, name in files), compiler.pous, lines,
                   compiler.initials)

    def block(self, name: str, count_ops: bool = False) -> StInstance:
        """A new instance of the FUNCTION_BLOCK (or PROGRAM) ``name``, every variable at its
        initial value.

        With ``count_ops`` it runs a variant of the code that counts executed operations."""
        pou = self._pous.get(name.lower())
        if pou is None or not pou.is_block:
            blocks = ", ".join(p.name for p in self._pous.values() if p.is_block)
            raise InputError(f"{self.name} has no FUNCTION_BLOCK '{name}' (it has: {blocks})")
        if count_ops:
            ops = Counter()
            namespace = dict(_HELPERS, _ops=ops, **self._initials)
            exec(self._counting, namespace)   # noqa: S102 (our code)
        else:
            ops, namespace = None, self._plain
        return StInstance(pou, namespace[f"FB_{pou.key}"](), ops)


class StInstance:
    """One FUNCTION_BLOCK instance: call it to run a cycle, index it to read or write state."""

    def __init__(self, pou: _Pou, state, ops: Counter | None):
        self._pou, self._state, self._ops = pou, state, ops
        self._run = state._run
        self._inputs = {k: (f"v_{k}", _CONVERT[v.type]) for k, v in pou.vars.items()
                        if v.kind == "input" and v.type in _SCALARS}

    def __call__(self, **inputs) -> None:
        """Sets the named scalar VAR_INPUTs (case-insensitive) and runs the body once."""
        state = self._state
        for name, value in inputs.items():
            slot = self._inputs.get(name.lower())
            if slot is None:
                raise InputError(f"{self._pou.name} has no scalar VAR_INPUT '{name}' (it has: "
                                 f"{', '.join(self._inputs)}; set STRUCT fields by indexing)")
            try:
                setattr(state, slot[0], slot[1](value))
            except (TypeError, ValueError) as error:
                raise InputError(f"{self._pou.name}.{name} = {value!r}: {error}") from None
        self._run()

    @property
    def ops(self) -> dict[str, int]:
        """Executed operations since creation by category: ``float`` (arithmetic and
        comparisons with an LREAL operand), ``int``, ``bool`` (AND OR NOT XOR, comparisons
        of BOOLs), ``index`` (array indexing), ``call`` (user FUNCTIONs), ``loop`` (FOR and
        WHILE tests) and each standard function by name (``EXP``, ``MIN``, ...)."""
        if self._ops is None:
            raise InputError(f"{self._pou.name}: operations are counted only in an instance "
                             "made with block(name, count_ops=True)")
        return self._ops

    def _locate(self, dotted: str):
        """The object holding ``dotted`` (None for a constant), its attribute and _Var."""
        first, *fields = dotted.lower().split(".")
        var = self._pou.vars.get(first)
        if var is None:
            raise InputError(f"{self._pou.name} has no variable '{dotted}' (it has: "
                             f"{', '.join(self._pou.vars)})")
        holder, attr = (None if var.kind == "const" else self._state), f"v_{first}"
        for name in fields:
            if isinstance(var.type, _Block):
                found = var.type.pou.vars.get(name)
                found = found if found is not None and found.kind in (
                    "input", "output", "var") else None
            else:
                found = var.type.fields.get(name) if isinstance(var.type, _Struct) else None
            if found is None:
                raise InputError(f"{self._pou.name}: '{dotted}' names no STRUCT field or "
                                 "variable of an instance")
            holder, attr, var = getattr(holder, attr), f"v_{name}", found
        if isinstance(var.type, _Struct):
            raise InputError(f"{self._pou.name}: '{dotted}' is a STRUCT; name one of its "
                             f"fields ({', '.join(var.type.fields)})")
        if isinstance(var.type, _Block):
            raise InputError(f"{self._pou.name}: '{dotted}' is an instance of "
                             f"{var.type.pou.name}; name one of its variables")
        return holder, attr, var

    def __getitem__(self, dotted: str):
        """A variable or field: ``inst["command"]``, ``inst["prm.kp"]``; an ARRAY is the live
        Python list, indexed from 0 (ST index lo + i is item i)."""
        holder, attr, var = self._locate(dotted)
        return var.init if holder is None else getattr(holder, attr)

    def __setitem__(self, dotted: str, value) -> None:
        """Writes a scalar variable or field, or every element of an ARRAY."""
        holder, attr, var = self._locate(dotted)
        if holder is None:
            raise InputError(f"{self._pou.name}: '{dotted}' is a constant")
        try:
            if isinstance(var.type, _Array):
                values = [_CONVERT[var.type.elem](v) for v in value]
                if len(values) != var.type.hi - var.type.lo + 1:
                    raise ValueError(f"needs {var.type.hi - var.type.lo + 1} values")
                getattr(holder, attr)[:] = values
            else:
                setattr(holder, attr, _CONVERT[var.type](value))
        except (TypeError, ValueError) as error:
            raise InputError(f"{self._pou.name}.{dotted} = {value!r}: {error}") from None
