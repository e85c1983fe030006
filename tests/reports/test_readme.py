from pathlib import Path

import pytest

from pipeline.reports.readme import readme_blocks_current, spliced, table_body

ROOT = Path(__file__).resolve().parents[2]


END = (
    "<!-- episode_end:start -->\n| e |\n<!-- episode_end:end -->\n"
    "<!-- episode_end_versus:start -->\n| v |\n<!-- episode_end_versus:end -->\n"
)


def _tables(tmp_path, two: str, three: str) -> Path:
    (tmp_path / "reports/experiments/episode_end").mkdir(parents=True)
    (tmp_path / "reports/table2.md").write_text(two)
    (tmp_path / "reports/table3.md").write_text(three)
    (tmp_path / "reports/experiments/episode_end/comparison.md").write_text("Validation.\n\n| e |\n")
    (tmp_path / "reports/experiments/episode_end/versus.md").write_text("One run.\n\n| v |\n")
    return tmp_path


def test_splice_replaces_only_the_blocks(tmp_path):
    root = _tables(tmp_path, "# T2\n\nintro\n\n| a |\n|---|\n| 1 |\n\nverdict\n", "# T3\n| b |\n")
    readme = (
        "top\n<!-- table2:start -->\nold\n<!-- table2:end -->\nmid\n<!-- table3:start -->\n<!-- table3:end -->\nend\n"
        + END
    )
    out = spliced(readme, root)
    assert out == (
        "top\n<!-- table2:start -->\n| a |\n|---|\n| 1 |\n\nverdict\n<!-- table2:end -->\n"
        "mid\n<!-- table3:start -->\n| b |\n<!-- table3:end -->\nend\n" + END
    )
    assert spliced(out, root) == out


def test_missing_marker_is_named(tmp_path):
    root = _tables(tmp_path, "| a |\n", "| b |\n")
    with pytest.raises(ValueError, match="table3:start"):
        spliced("<!-- table2:start -->\n<!-- table2:end -->\n", root)


def test_table_body_needs_a_table():
    with pytest.raises(ValueError, match="no table"):
        table_body("# only a title\n")


def test_committed_readme_shows_the_generated_tables():
    # the README's Results tables are the report stage's files, not numbers typed by hand
    assert readme_blocks_current(ROOT), "run `python -m pipeline.reports.readme` after `dvc repro`"
