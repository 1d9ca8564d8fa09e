"""Rig logs (docs/logs.md): exact round trips, measured values, and one-line validation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dtaas import Params, load_scenario, simulate
from dtaas.cli import main
from dtaas.errors import InputError
from dtaas.logs import REQUIRED, RigLog, log_from_result, read_log, write_log

N = 50
TS = 1.0e-3


def synthetic_log(ref: bool = True, n: int = N) -> RigLog:
    """Full-precision random values of plausible size (no short decimals)."""
    rng = np.random.default_rng(7)
    pair = lambda lo, hi: rng.uniform(lo, hi, (n, 2))   # noqa: E731
    return RigLog(t=np.arange(n) * TS, u=pair(-10.0, 10.0), x=pair(0.0, 0.8),
                  p1=pair(0.3e6, 25e6), p2=pair(0.3e6, 25e6),
                  ref=pair(0.0, 0.8) if ref else None, source="synthetic")


def assert_same_bits(a: RigLog, b: RigLog) -> None:
    for name in ("t", "u", "x", "p1", "p2", "ref"):
        va, vb = getattr(a, name), getattr(b, name)
        if va is None:
            assert vb is None, name
            continue
        assert va.shape == vb.shape and va.dtype == vb.dtype == np.float64, name
        assert np.array_equal(va.view(np.uint64), vb.view(np.uint64)), name


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
@pytest.mark.parametrize("ref", [True, False])
def test_written_then_read_is_bit_identical(tmp_path, suffix, ref):
    log = synthetic_log(ref)
    path = tmp_path / f"log{suffix}"
    write_log(path, log)
    back = read_log(path)
    assert_same_bits(log, back)
    assert back.source == str(path) and back.sample_time == pytest.approx(TS, rel=1e-12)


def test_csv_holds_the_documented_columns_and_extra_columns_in_any_order_are_ignored(tmp_path):
    log = synthetic_log()
    path = tmp_path / "log.csv"
    write_log(path, log)
    header, *rows = path.read_text().splitlines()
    assert header.split(",") == ["t", "front_u", "front_x", "front_p1", "front_p2", "front_ref",
                                 "rear_u", "rear_x", "rear_p1", "rear_p2", "rear_ref"]
    cols = header.split(",")
    order = [10, 3, 0, 7, 1, 9, 4, 2, 8, 6, 5]
    lines = [",".join(["cycle"] + [cols[j] for j in order])]
    lines += [",".join([str(k)] + [r.split(",")[j] for j in order]) for k, r in enumerate(rows)]
    shuffled = tmp_path / "shuffled.csv"
    shuffled.write_text("\n".join(lines) + "\n\n")        # a blank line at the end is fine
    assert_same_bits(log, read_log(shuffled))


def test_a_simulated_log_holds_the_measured_not_the_true_signals():
    params = Params()
    sc = dataclasses.replace(load_scenario("step"), duration=1.2)
    r = simulate(sc, "asmc", params=params)
    log = log_from_result(r)
    for name, measured, true in (("x", r.x_meas, r.x), ("p1", r.p1_meas, r.p1),
                                 ("p2", r.p2_meas, r.p2)):
        got = getattr(log, name)
        assert np.array_equal(got, measured), name
    s = params.sensors
    assert 0.5 * s.position_noise < np.std(log.x - r.x) < 2.0 * s.position_noise
    for got, true in ((log.p1, r.p1), (log.p2, r.p2)):
        spread = np.std(got - true) / (s.pressure_noise * s.pressure_range)
        assert 0.5 < spread < 2.0
    for got, step in ((log.x, s.position_resolution),
                      (log.p1, s.pressure_range / (2 ** s.pressure_bits - 1))):
        np.testing.assert_allclose(got / step, np.round(got / step), atol=1e-6)   # quantised
    assert np.array_equal(log.u, r.u) and np.array_equal(log.ref, r.x_ref)
    assert np.all(log.u[0] == 0.0) and np.any(log.u[1] != 0.0)   # computation delay


# --- validation ----------------------------------------------------------------------------
def _csv_rows(tmp_path, ref: bool = True) -> list[list[str]]:
    path = tmp_path / "valid.csv"
    write_log(path, synthetic_log(ref))
    return [line.split(",") for line in path.read_text().splitlines()]


def _set(rows, column, row, value):
    rows[row][rows[0].index(column)] = value
    return rows


def _drop(rows, column):
    j = rows[0].index(column)
    return [r[:j] + r[j + 1:] for r in rows]


def _scale(rows, column, factor):
    j = rows[0].index(column)
    return [rows[0]] + [r[:j] + [repr(float(r[j]) * factor)] + r[j + 1:] for r in rows[1:]]


def _t(row):
    return f"{(row - 1) * TS:.6g}"


CASES = {
    "missing column": (lambda r: _drop(r, "rear_p2"),
                       ["no column 'rear_p2'",
                        "required (both cylinders): " + ", ".join(REQUIRED)]),
    "one reference": (lambda r: _drop(r, "rear_ref"), ["'front_ref' without 'rear_ref'"]),
    "too few rows": (lambda r: r[:4], ["3 data rows", "at least 10"]),
    "non-numeric": (lambda r: _set(r, "front_x", 5, "abc"),
                    ["column front_x, row 5: 'abc' is not a number"]),
    "empty cell": (lambda r: _set(r, "rear_p1", 12, ""),
                   [f"column rear_p1, row 12 (t = {_t(12)} s): empty or not finite (a gap)"]),
    "NaN": (lambda r: _set(r, "front_u", 30, "nan"), [f"column front_u, row 30 (t = {_t(30)} s)",
                                                      "gap"]),
    "time repeats": (lambda r: _set(r, "t", 4, r[3][0]),
                     ["column t, row 4: t = 0.002 s is not after the previous row's 0.002 s"]),
    "time jitters": (lambda r: _set(r, "t", 6, repr(5.5e-3)),
                     ["column t, row 6 (t = 0.0055 s)", "median step is 0.001 s", "1 %"]),
    "positions in mm": (lambda r: _scale(r, "front_x", 1000.0),
                        ["column front_x, row 1 (t = 0 s): ", "positions are in m, not mm"]),
    "reference in mm": (lambda r: _set(r, "rear_ref", 9, "300"),
                        [f"column rear_ref, row 9 (t = {_t(9)} s): 300.0 m is beyond +/-5 m"]),
    "pressure in bar": (lambda r: _scale(r, "front_p1", 1e-5),
                        ["column front_p1, row ", "pressures are in Pa, not bar or MPa"]),
    "pressure in MPa": (lambda r: _scale(r, "rear_p2", 1e-6), ["column rear_p2, row "]),
    "command in mV": (lambda r: _set(r, "rear_u", 40, "2500"),
                      [f"column rear_u, row 40 (t = {_t(40)} s): 2500.0 V is beyond +/-30 V"]),
    "ragged row": (lambda r: r[:7] + [r[7][:-1]] + r[8:], ["row 7: 10 fields, the header has 11"]),
    "column twice": (lambda r: [r[0][:-1] + ["front_x"]] + r[1:], ["front_x appears twice"]),
}


@pytest.mark.parametrize("case", CASES)
def test_a_bad_csv_gets_one_line_naming_the_file_column_and_row(tmp_path, case):
    change, expected = CASES[case]
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(",".join(r) for r in change(_csv_rows(tmp_path))) + "\n")
    with pytest.raises(InputError) as err:
        read_log(path)
    message = str(err.value)
    assert message.startswith(f"{path}: ") and "\n" not in message, message
    for part in expected:
        assert part in message, message


def test_the_row_of_a_wrong_pressure_unit_is_the_largest_value(tmp_path):
    rows = _scale(_csv_rows(tmp_path), "front_p1", 1e-5)
    j = rows[0].index("front_p1")
    k = max(range(1, len(rows)), key=lambda i: float(rows[i][j]))
    path = tmp_path / "bar.csv"
    path.write_text("\n".join(",".join(r) for r in rows) + "\n")
    with pytest.raises(InputError, match=rf"column front_p1, row {k} \(t = "):
        read_log(path)


FILES = {
    "empty": (b"", "empty file; the first line must be the header"),
    "binary": (b"t,front_u\n\x00\x01\x02\xff", "binary content (NUL bytes), not a CSV"),
    "not utf-8": ("t,front_x\n0.0,\u00e9\n".encode("latin-1"), "not UTF-8 text (byte 15)"),
    "semicolons": (b"t;front_u;front_x\n0;0;0\n",
                   "the header is one field 't;front_u;front_x'; separate the columns by commas"),
    "header only": (",".join(REQUIRED).encode() + b"\n", "0 data rows"),
}


@pytest.mark.parametrize("case", FILES)
def test_a_malformed_file_gets_one_line(tmp_path, case):
    content, expected = FILES[case]
    path = tmp_path / "f.csv"
    path.write_bytes(content)
    with pytest.raises(InputError) as err:
        read_log(path)
    assert str(err.value).startswith(f"{path}: {expected}"), str(err.value)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("name, expected", [
    ("missing.csv", "no such file"), ("folder.csv", "is a folder, not a log file"),
    ("missing.parquet", "no such file"), ("folder.parquet", "is a folder, not a log file"),
    ("log.txt", "unknown log format .txt; allowed: .csv, .parquet")])
def test_a_path_that_is_no_log_file_gets_one_line(tmp_path, name, expected):
    (tmp_path / "folder.csv").mkdir()
    (tmp_path / "folder.parquet").mkdir()
    (tmp_path / "log.txt").write_text("t\n")
    with pytest.raises(InputError) as err:
        read_log(tmp_path / name)
    assert str(err.value) == f"{tmp_path / name}: {expected}"


def test_parquet_is_validated_as_the_csv_is(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq
    path = tmp_path / "log.parquet"
    write_log(path, synthetic_log())
    table = pq.read_table(path)
    x = table["front_x"].to_pylist()
    x[4] = None
    pq.write_table(table.set_column(table.column_names.index("front_x"), "front_x",
                                    pa.array(x, pa.float64())), path)
    with pytest.raises(InputError, match=r"column front_x, row 5 \(t = 0.004 s\): empty or not"):
        read_log(path)
    words = [repr(v) for v in table["rear_u"].to_pylist()]
    words[2] = "3 V"
    pq.write_table(table.set_column(table.column_names.index("rear_u"), "rear_u",
                                    pa.array(words)), path)
    with pytest.raises(InputError, match=r"column rear_u, row 3: '3 V' is not a number"):
        read_log(path)
    path.write_text("t,front_u\n0,0\n")
    with pytest.raises(InputError, match=r"log.parquet: not a readable Parquet file \("):
        read_log(path)


def test_parquet_without_pyarrow_says_what_to_install(tmp_path, monkeypatch):
    import builtins
    real = builtins.__import__
    path = tmp_path / "log.parquet"
    write_log(path, synthetic_log())

    def no_pyarrow(name, *args, **kwargs):
        if name.startswith("pyarrow"):
            raise ImportError(name)
        return real(name, *args, **kwargs)
    monkeypatch.setattr(builtins, "__import__", no_pyarrow)
    with pytest.raises(InputError) as err:
        read_log(path)
    assert str(err.value) == f"reading {path} needs pyarrow: pip install 'dtaas[parquet]'"


def test_a_log_of_inconsistent_shapes_is_refused():
    log = synthetic_log()
    with pytest.raises(InputError, match=r"synthetic: p2 must have shape \(50, 2\)"):
        dataclasses.replace(log, p2=log.p2[:, :1])


# --- the command line ----------------------------------------------------------------------
@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_run_writes_a_log_that_reads_back_as_the_results_arrays(tmp_path, fmt):
    out = tmp_path / "run"
    assert main(["run", "step", "--controller", "pid", "--format", fmt, "--out", str(out)]) == 0
    log = read_log(out / f"log.{fmt}")
    r = simulate(load_scenario("step"), "pid")
    for name, arr in (("t", r.t), ("u", r.u), ("x", r.x_meas), ("p1", r.p1_meas),
                      ("p2", r.p2_meas), ("ref", r.x_ref)):
        assert np.array_equal(getattr(log, name), arr), name
    assert log.sample_time == pytest.approx(Params().simulation.sample_time, rel=1e-9)


# --- what identify and replay check (dtaas.identify.checks) ---------------------------------

LEVELS = """
name = "levels"
duration = 2.6
controller = "pid"
ranked = false

[reference]
front = { kind = "constant", value = 0.4 }
rear = { kind = "constant", value = 0.4 }

[[open_loop]]
start = 0.5
stop = 2.5
safe_stroke = [0.1, 0.7]
front = { shape = "steps", times = [0.5, 0.8, 1.0, 1.3, 1.5, 1.8, 2.0, 2.3], values = [3.0, 0, -3.2, 0, 5.0, 0, -5.3, 0] }
rear = { shape = "steps", times = [0.5, 0.8, 1.0, 1.3, 1.5, 1.8, 2.0, 2.3], values = [-3.2, 0, 3.0, 0, -5.3, 0, 5.0, 0] }

[[window]]
name = "all"
start = 0.0
band = 0.001
"""


@pytest.fixture(scope="module")
def levels_log(tmp_path_factory) -> RigLog:
    """A 2.6 s run with four open-loop levels beyond the dead zone per cylinder."""
    path = tmp_path_factory.mktemp("levels") / "levels.toml"
    path.write_text(LEVELS, encoding="utf-8")
    return log_from_result(simulate(load_scenario(path), "pid"))


def _decimated(log: RigLog) -> RigLog:
    return dataclasses.replace(log, t=log.t[::2], u=log.u[::2], x=log.x[::2], p1=log.p1[::2],
                               p2=log.p2[::2], ref=log.ref[::2])


def _reversed_front(log: RigLog) -> RigLog:
    return dataclasses.replace(log, u=log.u * np.array([-1.0, 1.0]))


@pytest.mark.parametrize("command", ["identify", "replay"])
@pytest.mark.parametrize("bad, expected", [
    (_decimated, ["column t: the step is 0.002 s (500 Hz)", "sample time is 0.001 s",
                  "log every controller cycle", "[simulation] sample_time"]),
    (lambda log: dataclasses.replace(log, t=log.t * 1000.0),
     ["column t: the step is 1,", "t is in s, not ms"]),
    (_reversed_front, ["the front rod moves against its command on 4 of 4 open-loop levels",
                       "a positive front_u must extend the rod", "polarity"]),
])
def test_identify_and_replay_refuse_a_log_off_the_model_in_one_line(levels_log, tmp_path,
                                                                    capsys, command, bad,
                                                                    expected):
    """Refused before any work: a 500 Hz log (the fit's intervals missed the truth), t in ms
    (was 'a non-finite state'), a valve of reversed polarity (was a fit failing after 90 s)."""
    log = tmp_path / "bad.csv"
    write_log(log, bad(levels_log))
    out = tmp_path / ("fit" if command == "identify" else "replay")
    args = [command, str(log), "--out", str(out / "fit.toml" if command == "identify" else out)]
    assert main(args) == 2
    err = [line for line in capsys.readouterr().err.splitlines()
           if not line.startswith("compiling the simulator")]
    assert len(err) == 1 and err[0].startswith(f"dtaas: error: {log}: "), err
    for needle in expected:
        assert needle in err[0], needle
    assert not out.exists()


def test_the_checks_pass_a_log_that_keeps_the_conventions(levels_log):
    from dtaas.identify.checks import check_logs, check_polarity
    from dtaas.identify.start import held_levels
    check_logs([levels_log], Params())
    for i in range(2):          # the levels the polarity check reads: four moving ones each
        assert len(held_levels(levels_log, i)) == 4
    rear = dataclasses.replace(levels_log, u=levels_log.u * np.array([1.0, -1.0]))
    with pytest.raises(InputError, match="the rear rod moves against its command"):
        check_polarity(rear, Params())
    # a log without open-loop levels (closed loop only) is not judged
    check_logs([log_from_result(simulate(load_scenario("step"), "pid"))], Params())


def test_a_log_at_another_sample_time_is_taken_with_that_sample_time(levels_log):
    from dtaas.logs import check_sample_time
    slow = _decimated(levels_log)
    check_sample_time(slow, 0.002)                     # a rig at 500 Hz, said so in --params
    with pytest.raises(InputError, match=r"the step is 1000, the model's sample time "
                                         r"0.001 s in us; t is in s, not us"):
        check_sample_time(dataclasses.replace(levels_log, t=levels_log.t * 1e6), 1e-3)
