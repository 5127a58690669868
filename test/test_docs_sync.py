"""config/estimator.yaml, docs/parameters.md and the layout table match the code."""

from __future__ import annotations

from pathlib import Path

import yaml

from irld_ros.core.config import EstimatorConfig
from irld_ros.interfaces import person_model_layout
from irld_ros.node.param_docs import NODE_KEY, layout_table, main, markers, params_table, params_yaml
from irld_ros.node.settings import NodeSettings

ROOT = Path(__file__).resolve().parents[1]


def test_config_yaml_is_generated_from_the_settings():
    assert (ROOT / "config" / "estimator.yaml").read_text() == params_yaml(), "run python -m irld_ros.node.param_docs --write"
    loaded = yaml.safe_load(params_yaml())[NODE_KEY]["ros__parameters"]
    for cls in (EstimatorConfig, NodeSettings):
        for name, value in vars(cls()).items():
            assert loaded[name] == value, name


def test_parameters_doc_lists_every_parameter_with_its_default():
    assert params_table() in (ROOT / "docs" / "parameters.md").read_text(), "run python -m irld_ros.node.param_docs --write"


def test_config_yaml_applies_to_any_node_name():
    assert list(yaml.safe_load(params_yaml())) == ["/**"]


def test_layout_tables_are_generated_from_the_published_layout():
    start, end = markers("person-model-layout")
    for path in (ROOT / "docs" / "interfaces.md", ROOT / "README.md", ROOT / "docs" / "node.md"):
        text = path.read_text()
        if path.name == "interfaces.md" or start in text:
            assert f"{start}\n{layout_table()}{end}" in text, f"run python -m irld_ros.node.param_docs --write ({path.name})"
    assert [size for _, size, _ in person_model_layout(("land", "pit"))] == [2, 5, 5, 50, 50, 10, 2]
    assert "| `probs` | 50 | `probs[(k * 5 + a) * 5 + o]` |" in layout_table()


def test_check_mode_reports_a_stale_file(tmp_path, capsys):
    (tmp_path / "config").mkdir()
    (tmp_path / "config" / "estimator.yaml").write_text(params_yaml().replace("beta: 5.0", "beta: 4.0"))
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "parameters.md").write_text("# x\n\n" + params_table())
    assert main(["--root", str(tmp_path)]) == 1
    assert "out of date" in capsys.readouterr().err
    assert main(["--root", str(tmp_path), "--write"]) == 0
    assert main(["--root", str(tmp_path)]) == 0
