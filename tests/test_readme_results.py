"""scripts/readme_results.py: the README shows the experiments' tables, copied from results/."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("readme_results", ROOT / "scripts/readme_results.py")
readme_results = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(readme_results)

TABLE = "# regions: pick_bottle_from_shelf\n\n| method | ID |\n|---|---|\n| AM | 96.7 |\n\n## Claims\n\nnone\n"


def _setup(tmp_path: Path) -> tuple[Path, Path]:
    results = tmp_path / "results"
    results.mkdir()
    (results / "regions_pick_bottle_from_shelf.md").write_text(TABLE)
    readme = tmp_path / "README.md"
    readme.write_text("intro\n<!-- results:begin -->\nold\n<!-- results:end -->\nafter\n")
    return readme, results


def test_the_tables_are_copied_folded_between_the_markers(tmp_path):
    readme, results = _setup(tmp_path)
    args = ["--readme", str(readme), "--results", str(results)]
    assert readme_results.main([*args, "--check"]) == 1  # "old" is stale
    assert readme_results.main(args) == 0
    text = readme.read_text()
    assert text.startswith("intro\n<!-- results:begin -->\n\n<details>") and text.endswith(
        "after\n"
    )
    assert "<summary>regions: pick_bottle_from_shelf" in text and "| AM | 96.7 |" in text
    assert "#### Claims" in text and "old" not in text  # headings demoted below the README's
    assert readme_results.main([*args, "--check"]) == 0


def test_a_readme_without_the_markers_is_refused(tmp_path):
    readme, results = _setup(tmp_path)
    readme.write_text("no markers\n")
    with pytest.raises(SystemExit, match="results:begin"):
        readme_results.main(["--readme", str(readme), "--results", str(results)])


def test_the_committed_readme_has_the_region():
    text = (ROOT / "README.md").read_text()
    assert text.count(readme_results.BEGIN) == 1 and text.count(readme_results.END) == 1
