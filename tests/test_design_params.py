"""``--design-params``: the controllers believe one model (an identified one, say) while the
plant keeps ``--params``, on every command that runs or exports a controller."""

import json

import pytest

from dtaas import load_scenario, simulate
from dtaas.cli import main
from dtaas.metrics import result_metrics
from dtaas.params import load_params

# a design model whose dead-zone inverse is off the nominal valve by about 0.4 V
DESIGN = "[valve]\ndeadzone_upper = 0.8\ndeadzone_lower = -1.1\n"


@pytest.fixture(scope="module")
def design(tmp_path_factory):
    path = tmp_path_factory.mktemp("design") / "identified.toml"
    path.write_text(DESIGN, encoding="utf-8")
    return path


def _metrics(folder, controller):
    doc = json.loads((folder / "metrics.json").read_text())
    return doc, doc["controllers"][controller]


@pytest.mark.parametrize("command", ["run", "compare"])
def test_run_and_compare_control_the_plant_with_the_design_model(command, design, tmp_path):
    extra = ["--controller", "asmc"] if command == "run" else []
    out = tmp_path / "out"
    assert main([command, "step", *extra, "--design-params", str(design),
                 "--out", str(out)]) == 0
    doc, got = _metrics(out, "asmc")
    believed = simulate(load_scenario("step"), "asmc", design_params=load_params(design))
    plain = simulate(load_scenario("step"), "asmc")
    expected = result_metrics(believed)
    for cyl in ("front", "rear"):
        assert got[cyl]["mean_abs_error_mm"] == pytest.approx(
            expected[cyl]["mean_abs_error_mm"], rel=1e-12)
        assert got[cyl]["mean_abs_error_mm"] != pytest.approx(
            result_metrics(plain)[cyl]["mean_abs_error_mm"], rel=1e-6)
    assert doc["provenance"]["design_params"]["path"] == str(design)
    assert len(doc["provenance"]["design_params"]["sha256"]) == 64
    assert doc["provenance"]["params"]["path"] is None        # the plant stays nominal


def test_without_design_params_the_provenance_says_none(tmp_path):
    out = tmp_path / "out"
    assert main(["run", "step", "--controller", "pid", "--out", str(out)]) == 0
    doc, _ = _metrics(out, "pid")
    assert doc["provenance"]["design_params"] == {"path": None, "sha256": None}


def test_report_names_the_design_model_and_uses_it(design, tmp_path):
    """A dead-zone inverse 0.4 V off is a worse design model, not a fault: the report is
    written and no controller raises one (exit code 0, not 3)."""
    out = tmp_path / "report"
    assert main(["report", "--design-params", str(design), "--out", str(out)]) == 0
    head = (out / "report.md").read_text().splitlines()[2]
    assert f"the controllers' design model: `{design}`" in head
    doc, got = _metrics(out / "step", "asmc")
    expected = result_metrics(simulate(load_scenario("step"), "asmc",
                                       design_params=load_params(design)))
    assert got["front"]["mean_abs_error_mm"] == pytest.approx(
        expected["front"]["mean_abs_error_mm"], rel=1e-12)


def test_robustness_draws_plants_but_keeps_the_design_model(design, tmp_path):
    runs = {}
    for name, extra in (("believed", ["--design-params", str(design)]), ("base", [])):
        out = tmp_path / name
        assert main(["robustness", "step", "--runs", "2", "--workers", "1", *extra,
                     "--out", str(out)]) == 0
        runs[name] = json.loads((out / "summary.json").read_text())
    assert runs["believed"]["design_model"] == str(design)
    assert runs["base"]["design_model"] == "nominal"
    assert runs["believed"]["provenance"]["design_params"]["path"] == str(design)
    assert (runs["believed"]["summary"]["asmc"]["front"]["median_all"]
            != runs["base"]["summary"]["asmc"]["front"]["median_all"])


def test_export_takes_the_design_model_from_design_params(design, tmp_path):
    by_design, by_params = tmp_path / "design", tmp_path / "params"
    assert main(["export", "c", "--controller", "asmc", "--design-params", str(design),
                 "--out", str(by_design)]) == 0
    assert main(["export", "c", "--controller", "asmc", "--params", str(design),
                 "--out", str(by_params)]) == 0
    assert main(["export", "c", "--controller", "asmc", "--out", str(tmp_path / "nom")]) == 0
    text = (by_design / "dtaas_asmc.c").read_text()
    assert text == (by_params / "dtaas_asmc.c").read_text()
    assert text != (tmp_path / "nom" / "dtaas_asmc.c").read_text()
    assert "0.8" in text and str(design) in text
