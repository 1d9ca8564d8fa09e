"""Partial gain files merge over the paper set; what they do give is still checked."""

import numpy as np
import pytest

from dtaas import InputError, Params, load_gains
from dtaas.control.gains import SCHEMA, _validate
from dtaas.control.layout import G_GAMMA

PAPER = load_gains("paper")


def _gain_file(tmp_path, text: str, name: str = "mine.toml"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _error(path) -> str:
    with pytest.raises(InputError) as info:
        load_gains(path)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"gain file {path}: "), msg
    return msg


def test_one_key_changes_that_key_and_nothing_else(tmp_path):
    gs = load_gains(_gain_file(tmp_path, "[asmc]\ngamma = 80\n", "fast-observer.toml"))
    assert gs.name == "fast-observer"
    assert gs.values["asmc"]["gamma"] == 80
    expected = {s: dict(t) for s, t in PAPER.values.items()}
    expected["asmc"]["gamma"] = 80
    assert gs.values == expected
    # and in the SI vector the law sees: only the gamma slot differs (1/s^2, no conversion)
    mine, paper = gs.vector("asmc", Params()), PAPER.vector("asmc", Params())
    differs = np.flatnonzero(mine != paper)
    assert differs.tolist() == [G_GAMMA] and mine[G_GAMMA] == 80.0


def test_a_file_without_tables_is_the_paper_set(tmp_path):
    gs = load_gains(_gain_file(tmp_path, 'description = "paper, renamed"\n'))
    assert gs.name == "mine" and gs.values == PAPER.values


def test_given_tables_and_keys_from_several_sections_all_apply(tmp_path):
    gs = load_gains(_gain_file(tmp_path, "[safety]\nwatchdog_time = 0.5\n"
                                         "[pid]\nkp = 0.4\nki = 0.0\n"))
    assert gs.values["safety"] == {**PAPER.values["safety"], "watchdog_time": 0.5}
    assert gs.values["pid"] == {**PAPER.values["pid"], "kp": 0.4, "ki": 0.0}
    assert gs.values["smc"] == PAPER.values["smc"] and gs.values["asmc"] == PAPER.values["asmc"]


@pytest.mark.parametrize("text, fragments", [
    ("[asmc]\ngama = 80\n", ["unknown key asmc.gama", "allowed: k1,", "gamma"]),
    ("[mpc]\nhorizon = 10\n", ["unknown table [mpc]", "allowed: safety, pid, smc, asmc"]),
    ("gamma = 80\n", ["unknown table [gamma]", "allowed"]),        # the header forgotten
    ("[asmc]\ngamma = -1.0\n", ["asmc.gamma = -1.0", ">= 0", "[1/s^2]"]),
    ("[asmc]\nobserver = 1\n", ["asmc.observer = 1", "true or false"]),
    ("[pid]\nkp = nan\n", ["pid.kp = nan", "finite"]),
    ("pid = 0.19\n", ["[pid] must be a table", "got 0.19"]),
])
def test_what_a_partial_file_gives_is_still_checked(tmp_path, text, fragments):
    msg = _error(_gain_file(tmp_path, text))
    for fragment in fragments:
        assert fragment in msg, msg


def test_a_built_in_set_must_be_complete():
    """The built-in sets and the tuner's files are checked without a base (no merge)."""
    data = {s: dict(t) for s, t in PAPER.values.items()}
    del data["pid"]["kp"]
    with pytest.raises(InputError, match=r"built-in gains 'x': missing key pid\.kp \[V/mm\]"):
        _validate(data, "built-in gains 'x'")
    data["pid"]["kp"] = PAPER.values["pid"]["kp"]
    del data["smc"]
    with pytest.raises(InputError, match=r"missing table \[smc\]"):
        _validate(data, "built-in gains 'x'")
    assert set(_validate(PAPER.values, "built-in gains 'x'")) == set(SCHEMA)
