"""gcs.report's modules depend one way: data <- figures <- px4_overlay <- report (export_mcap on
none of them), counting imports inside functions too; and the names report.py has always
offered stay importable from it."""

import ast
from pathlib import Path

import gcs.report

PACKAGE = Path(gcs.report.__file__).parent
ALLOWED = {
    "data": set(),
    "figures": {"data"},
    "px4_overlay": {"figures"},
    "report": {"data", "figures", "px4_overlay"},
    "export_mcap": set(),
}


def _report_imports(path: Path) -> set[str]:
    """The gcs.report modules ``path`` imports, anywhere in the file."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        for name in names:
            parts = name.split(".")
            if parts[:2] == ["gcs", "report"] and len(parts) > 2 and parts[2] in ALLOWED:
                out.add(parts[2])
    return out


def test_the_report_modules_depend_one_way() -> None:
    modules = {p.stem for p in PACKAGE.glob("*.py")} - {"__init__"}
    assert modules == set(ALLOWED)
    for name in modules:
        assert _report_imports(PACKAGE / f"{name}.py") - {name} <= ALLOWED[name], name


def test_the_report_names_stay_importable_from_report() -> None:
    from gcs.report import data, figures, report

    for name in ("ReportData", "ReportError", "TrialData", "load_session", "AXIS_NAMES"):
        assert getattr(report, name) is getattr(data, name)
    for name in ("figure_paths", "figure_axis", "figure_learning_curve", "figure_disturbance"):
        assert getattr(report, name) is getattr(figures, name)
    for name in ("learning_rows", "table_markdown", "table_csv", "write_report"):
        assert callable(getattr(report, name))
    assert callable(report.add_report_parser) and callable(report.run_report)
