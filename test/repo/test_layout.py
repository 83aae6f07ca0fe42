"""test/ mirrors the package: each test file sits in the folder of the subpackage it tests
(core/: the top-level modules, repo/: the whole repository), the multi-process tests in
integration/ (nodes over DDS, Dask clusters, colcon; what ``make test-fast`` leaves out), no
test file at test/ itself."""

from __future__ import annotations

import ast
from pathlib import Path

TEST = Path(__file__).resolve().parents[1]
PACKAGE = TEST.parent / "deva_ros"
OWN_FOLDERS = {"core", "repo", "integration"}
MARKER = "pytest.mark.integration"  # (how the examples below spell it)


def marked_integration(source: str) -> bool:
    """Whether the module uses the marker ``<pytest>.mark.integration`` anywhere."""
    return any(
        isinstance(node, ast.Attribute)
        and node.attr == "integration"
        and isinstance(node.value, ast.Attribute)
        and node.value.attr == "mark"
        for node in ast.walk(ast.parse(source))
    )


def misplaced(test: Path = TEST, package: Path = PACKAGE) -> list[str]:
    """Test files outside the layout, each with the reason."""
    subpackages = {p.parent.name for p in package.glob("*/__init__.py")}
    found = [f"{p.name}: at test/ itself" for p in sorted(test.glob("test_*.py"))]
    for path in sorted(test.glob("*/test_*.py")):
        folder, name = path.parent.name, f"{path.parent.name}/{path.name}"
        if folder not in subpackages | OWN_FOLDERS:
            found.append(f"{name}: {folder}/ is no subpackage of deva_ros")
        elif folder != "integration" and marked_integration(path.read_text("utf-8")):
            found.append(f"{name}: marked integration outside integration/")
    return found


def test_every_test_file_is_in_its_folder() -> None:
    assert misplaced() == []


def test_the_check_finds_each_misplaced_file(tmp_path: Path) -> None:
    (tmp_path / "pkg" / "physics").mkdir(parents=True)
    (tmp_path / "pkg" / "physics" / "__init__.py").write_text("")
    for name, text in {
        "test_root.py": "",
        "physics/test_ok.py": "",
        "physics/test_dds.py": f"pytestmark = [{MARKER}]\n",
        "integration/test_dds.py": f"pytestmark = [{MARKER}]\n",
        "plants/test_typo.py": "",
    }.items():
        (tmp_path / "test" / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / "test" / name).write_text(text)
    assert misplaced(tmp_path / "test", tmp_path / "pkg") == [
        "test_root.py: at test/ itself",
        "physics/test_dds.py: marked integration outside integration/",
        "plants/test_typo.py: plants/ is no subpackage of deva_ros",
    ]
