"""Rig logs: the sampled commands and measurements of both cylinders, as a CSV or Parquet file.

A log holds ``t`` [s] and, per cylinder ``front`` and ``rear``, the valve command ``<cyl>_u``
[V] held over ``[t_k, t_k+1)``, the measured rod position ``<cyl>_x`` [m] and chamber
pressures ``<cyl>_p1`` (cap side), ``<cyl>_p2`` (rod side) [Pa] at ``t_k``, and optionally
the position reference ``<cyl>_ref`` [m]. :func:`read_log` validates a file and names the
column and row of what is wrong; :func:`check_sample_time` refuses a log that is not at the
model's sample time; :func:`log_from_result` turns a simulated run into the log a rig would
have written. Format, conventions and rules: docs/logs.md.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError
from .params import shown, shown_name
from .plant.layout import CYLINDERS

SIGNALS = ("u", "x", "p1", "p2")          # per cylinder, required
REQUIRED = ("t",) + tuple(f"{c}_{s}" for c in CYLINDERS for s in SIGNALS)
OPTIONAL = tuple(f"{c}_ref" for c in CYLINDERS)
FORMATS = (".csv", ".parquet")

# Fewer rows show neither a sample time nor any of the plant's dynamics (the spool's time
# constant alone is about 8 samples at 1 kHz).
MIN_ROWS = 10
# Largest allowed deviation of one time step from the median step, relative to it: a PLC
# that logs every cycle jitters far less; more means missed cycles or an event-driven logger.
# The same for the mean step against the model's sample time (check_sample_time).
JITTER_TOLERANCE = 0.01
# Time units a t column is found in by mistake, by their factor to s: a PLC's cycle counter
# times a cycle of 1 ms gives t in ms (a 1 kHz log's step is then 1.0).
TIME_UNITS = {"ms": 1.0e-3, "us": 1.0e-6}
# Largest rod position or reference [m]: the rig's stroke is 0.8 m and cylinders of this kind
# stay below a few metres, so anything beyond is in mm (300 for 0.3 m).
MAX_POSITION = 5.0
# Largest valve command [V]: amplifier inputs are +/-10 V (at most +/-24 V); beyond this the
# command is in mV or in % of full opening.
MAX_COMMAND = 30.0
# A pressure column must exceed this somewhere [Pa]: a loaded chamber sits at several MPa
# and never below the tank pressure (0.3 MPa); a column that stays below 10 kPa is in bar
# (at most 250 here), MPa or psi.
MIN_PRESSURE_PEAK = 1.0e4


@dataclass(frozen=True)
class RigLog:
    """One log of both cylinders [front, rear], SI units; ``source`` names it in messages."""
    t: np.ndarray            # (N,) [s], regular sample instants
    u: np.ndarray            # (N, 2) [V] valve command held over [t_k, t_k+1)
    x: np.ndarray            # (N, 2) [m] measured rod positions at t_k
    p1: np.ndarray           # (N, 2) [Pa] measured cap-side pressures at t_k
    p2: np.ndarray           # (N, 2) [Pa] measured rod-side pressures at t_k
    ref: np.ndarray | None   # (N, 2) [m] position references, if logged
    source: str              # what to call it in messages (the file name)

    def __post_init__(self) -> None:
        n = np.shape(self.t)
        if len(n) != 1:
            raise InputError(f"{self.source}: t must be one-dimensional (N,), got shape {n}")
        for name in ("u", "x", "p1", "p2") + (("ref",) if self.ref is not None else ()):
            shape = np.shape(getattr(self, name))
            if shape != (n[0], 2):
                raise InputError(f"{self.source}: {name} must have shape ({n[0]}, 2) "
                                 f"[front, rear], got {shape}")

    @property
    def sample_time(self) -> float:
        """The mean time step [s]."""
        return float(self.t[-1] - self.t[0]) / (len(self.t) - 1)

    def columns(self) -> dict[str, np.ndarray]:
        """The file's columns by name, in the written order."""
        out = {"t": self.t}
        for i, cyl in enumerate(CYLINDERS):
            for name in SIGNALS + (("ref",) if self.ref is not None else ()):
                out[f"{cyl}_{name}"] = getattr(self, name)[:, i]
        return out


def log_from_result(result) -> RigLog:
    """A simulated run (:class:`dtaas.simulate.Result`) as a rig would log it: the command
    applied over each sample (after the computation delay), the measured (noisy, quantised)
    position and pressures, and the reference."""
    copy = np.ascontiguousarray
    return RigLog(t=copy(result.t), u=copy(result.u), x=copy(result.x_meas),
                  p1=copy(result.p1_meas), p2=copy(result.p2_meas), ref=copy(result.x_ref),
                  source=f"simulated {result.controller} run of {result.scenario.name}")


def _suffix(path: Path, source: str) -> str:
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise InputError(f"{source}: unknown log format {shown_name(path.suffix or '(none)')};"
                         f" allowed: {', '.join(FORMATS)}")
    return suffix


def parquet(what: str):
    """``pyarrow`` and ``pyarrow.parquet``, or an InputError saying ``what`` needs them."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise InputError(f"{what} needs pyarrow: pip install 'dtaas[parquet]'") from None
    return pa, pq


def write_parquet(path: Path, columns: dict[str, np.ndarray]) -> None:
    """float64 columns at full precision, byte-stream-split encoded and zstd compressed."""
    pa, pq = parquet(f"writing {shown_name(path, 4096)}")
    pq.write_table(pa.table({name: np.asarray(v, dtype=np.float64)
                             for name, v in columns.items()}), path,
                   compression="zstd", compression_level=9, use_dictionary=False,
                   use_byte_stream_split=True)


def write_log(path: str | Path, log: RigLog) -> None:
    """Write ``log`` as CSV (every value as its shortest exact decimal, NaN as an empty cell)
    or Parquet, by the suffix of ``path``; an existing file is replaced."""
    path = Path(path)
    columns = log.columns()
    if _suffix(path, shown_name(path, 4096)) == ".parquet":
        write_parquet(path, columns)
        return
    cell = lambda v: repr(v) if math.isfinite(v) else ""   # noqa: E731
    lines = [",".join(columns)]
    lines += [",".join(map(cell, row)) for row in zip(*(v.tolist() for v in columns.values()))]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def read_log(path: str | Path) -> RigLog:
    """Read and validate a rig log (docs/logs.md): ``.csv``, or ``.parquet`` with pyarrow.

    Raises :class:`InputError`, one line naming the file, the column and the row, for a
    file that cannot be read, missing columns, non-numbers, gaps, time that does not
    increase by a constant step, too few rows, or values in the wrong unit.
    """
    path = Path(path)
    source = shown_name(path, 4096)
    _check_file(path, source)
    reader = _read_parquet if _suffix(path, source) == ".parquet" else _read_csv
    raw, n = reader(path, source)
    missing = [c for c in REQUIRED if c not in raw]
    if missing:
        raise InputError(f"{source}: no column {missing[0]!r}; required (both cylinders): "
                         f"{', '.join(REQUIRED)}"
                         f" (optional: {', '.join(OPTIONAL)}; other columns are ignored)")
    given = [c for c in OPTIONAL if c in raw]
    if len(given) == 1:
        other = next(c for c in OPTIONAL if c not in given)
        raise InputError(f"{source}: column {given[0]!r} without {other!r}: give the "
                         f"references of both cylinders or of neither")
    if n < MIN_ROWS:
        raise InputError(f"{source}: {n} data rows; a log needs at least {MIN_ROWS}")
    names = list(REQUIRED + tuple(given))
    values = {c: _numbers(raw[c], c, source) for c in names}
    t = values["t"]
    where = lambda c, k: (f"{source}: column {c}, row {k + 1}"   # noqa: E731
                          + (f" (t = {t[k]:.6g} s)" if c != "t" else ""))
    for c in names:
        bad = np.flatnonzero(~np.isfinite(values[c]))
        if bad.size:
            raise InputError(f"{where(c, bad[0])}: empty or not finite (a gap); every row "
                             f"needs a value")
    _check_time(t, source)
    _check_units(values, where)
    pair = lambda s: np.column_stack([values[f"{c}_{s}"] for c in CYLINDERS])  # noqa: E731
    return RigLog(t=t, u=pair("u"), x=pair("x"), p1=pair("p1"), p2=pair("p2"),
                  ref=pair("ref") if given else None, source=source)


def _check_file(path: Path, source: str) -> None:
    if path.is_dir():
        raise InputError(f"{source}: is a folder, not a log file")
    if not path.exists():
        raise InputError(f"{source}: no such file")


def _read_csv(path: Path, source: str) -> tuple[dict[str, list[str]], int]:
    """The CSV's columns by header name (cells as text) and its number of data rows."""
    try:
        data = path.read_bytes()
    except OSError as err:
        raise InputError(f"{source}: cannot be read ({err.strerror})") from None
    if b"\0" in data:
        raise InputError(f"{source}: binary content (NUL bytes), not a CSV text file")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise InputError(f"{source}: not UTF-8 text (byte {err.start + 1}), not a CSV text "
                         f"file") from None
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        rows = list(reader)
    except csv.Error as err:
        raise InputError(f"{source}: line {reader.line_num}: not valid CSV ({err})") from None
    while rows and not rows[-1]:
        rows.pop()                          # blank lines at the end
    if not rows:
        raise InputError(f"{source}: empty file; the first line must be the header "
                         f"({','.join(REQUIRED)})")
    header = [h.strip() for h in rows[0]]
    if len(header) == 1 and ";" in header[0]:
        raise InputError(f"{source}: the header is one field {shown(header[0])}; separate "
                         f"the columns by commas")
    twice = next((h for i, h in enumerate(header) if h in header[:i]), None)
    if twice is not None:
        raise InputError(f"{source}: column {shown_name(twice)} appears twice in the header")
    for k, row in enumerate(rows[1:], 1):
        if len(row) != len(header):
            raise InputError(f"{source}: row {k}: {len(row)} fields, the header has "
                             f"{len(header)}")
    return {h: [row[j] for row in rows[1:]] for j, h in enumerate(header)}, len(rows) - 1


def _read_parquet(path: Path, source: str) -> tuple[dict[str, object], int]:
    """The Parquet file's columns (float64 where numeric, NaN for nulls, else values to
    parse) and its number of rows."""
    pa, pq = parquet(f"reading {source}")
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as err:
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise InputError(f"{source}: not a readable Parquet file ({first})") from None
    out: dict[str, object] = {}
    for name in table.column_names:
        col = table[name]
        numeric = pa.types.is_floating(col.type) or pa.types.is_integer(col.type)
        out[name] = (col.cast(pa.float64()).to_numpy(zero_copy_only=False) if numeric
                     else ["" if v is None else str(v) for v in col.to_pylist()])
    return out, table.num_rows


def _numbers(cells, column: str, source: str) -> np.ndarray:
    """A column as float64; an empty cell is NaN (a gap, reported later)."""
    if isinstance(cells, np.ndarray):
        return cells
    try:
        return np.array([float(c) if c.strip() else math.nan for c in cells])
    except ValueError:
        k = next(k for k, c in enumerate(cells) if c.strip() and not _is_number(c))
        raise InputError(f"{source}: column {column}, row {k + 1}: {shown(cells[k])} is not "
                         f"a number") from None


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _check_time(t: np.ndarray, source: str) -> None:
    dt = np.diff(t)
    back = np.flatnonzero(dt <= 0.0)
    if back.size:
        k = back[0] + 1
        raise InputError(f"{source}: column t, row {k + 1}: t = {float(t[k])!r} s is not "
                         f"after the previous row's {float(t[k - 1])!r} s; time must increase")
    step = float(np.median(dt))
    off = np.flatnonzero(np.abs(dt - step) > JITTER_TOLERANCE * step)
    if off.size:
        k = off[0] + 1
        raise InputError(f"{source}: column t, row {k + 1} (t = {t[k]:.6g} s): step "
                         f"{dt[k - 1]:.6g} s from the previous row, the median step is "
                         f"{step:.6g} s; steps may differ by at most "
                         f"{100 * JITTER_TOLERANCE:g} % (log every cycle)")


def check_sample_time(log: RigLog, sample_time: float) -> None:
    """Refuse (one line) a log whose mean step is not the model's ``sample_time`` [s] within
    :data:`JITTER_TOLERANCE`: the model holds each command over one of its samples, so a
    decimated log (every second cycle, say) would shift its dynamics. A step that is the
    sample time in ms or us is named as such."""
    step = log.sample_time
    near = lambda s: abs(s / sample_time - 1.0) <= JITTER_TOLERANCE   # noqa: E731
    if near(step):
        return
    for unit, factor in TIME_UNITS.items():
        if near(step * factor):
            raise InputError(f"{log.source}: column t: the step is {step:g}, the model's "
                             f"sample time {sample_time:g} s in {unit}; t is in s, not {unit}")
    raise InputError(f"{log.source}: column t: the step is {step:.6g} s ({1.0 / step:.6g} Hz), "
                     f"the model's sample time is {sample_time:g} s ({1.0 / sample_time:g} "
                     f"Hz); log every controller cycle (a decimated log is refused), or set "
                     f"[simulation] sample_time of the --params plant to the rig's cycle")


# per signal: the largest magnitude allowed, its unit, and the mistake a larger value means
BOUNDS = {"x": (MAX_POSITION, "m", "positions are in m, not mm"),
          "ref": (MAX_POSITION, "m", "positions are in m, not mm"),
          "u": (MAX_COMMAND, "V", "commands are in V, not mV or %")}


def _check_units(values: dict[str, np.ndarray], where) -> None:
    for c, v in values.items():
        signal = c.split("_", 1)[-1]
        if signal in BOUNDS:
            limit, unit, hint = BOUNDS[signal]
            beyond = np.flatnonzero(np.abs(v) > limit)
            if beyond.size:
                k = beyond[0]
                raise InputError(f"{where(c, k)}: {float(v[k])!r} {unit} is beyond "
                                 f"+/-{limit:g} {unit}; {hint}")
        elif signal in ("p1", "p2"):
            k = int(np.argmax(np.abs(v)))
            if abs(v[k]) < MIN_PRESSURE_PEAK:
                raise InputError(f"{where(c, k)}: the largest pressure is {float(v[k])!r} Pa, "
                                 f"every value is below {MIN_PRESSURE_PEAK:g} Pa; pressures "
                                 f"are in Pa, not bar or MPa")
