"""Generated blocks in the docs (planner.docblocks): written, replaced, read back."""

from __future__ import annotations

import pytest

from planner.docblocks import DocBlockError, parse_table, read_block, stamp, write_block


def test_block_appended_then_replaced_keeping_the_text_around(tmp_path) -> None:
    doc = tmp_path / "d.md"
    doc.write_text("# Title\n\nprose before\n")
    write_block(doc, "live", "| a | b |\n|---|---|\n| 1 | 2 |", "cmd --x", commit="abc1234")
    text = doc.read_text()
    assert text.startswith("# Title\n\nprose before\n\n<!-- begin generated: live -->\n")
    assert "Written by `cmd --x` at commit abc1234." in text
    doc.write_text(text + "\nprose after\n")
    write_block(doc, "live", "| a | b |\n|---|---|\n| 3 | 4 |", "cmd --x", commit="def5678")
    text = doc.read_text()
    assert text.count("begin generated: live") == 1 and "| 3 | 4 |" in text
    assert "| 1 | 2 |" not in text and text.endswith("prose after\n")
    assert text.startswith("# Title\n\nprose before\n")
    assert doc.stat().st_mode & 0o044 == 0o044  # still readable by all (not the 600 of a temp)
    body = read_block(doc, "live")
    assert body.splitlines()[0] == stamp("cmd --x", "def5678")
    assert parse_table(body) == [{"a": "3", "b": "4"}]


def test_two_blocks_are_independent(tmp_path) -> None:
    doc = tmp_path / "d.md"
    write_block(doc, "one", "first", "c1", commit="1")
    write_block(doc, "two", "second", "c2", commit="2")
    write_block(doc, "one", "first again", "c1", commit="3")
    assert read_block(doc, "one").endswith("first again")
    assert read_block(doc, "two").endswith("second")


def test_broken_blocks_are_named(tmp_path) -> None:
    doc = tmp_path / "d.md"
    doc.write_text("<!-- begin generated: x -->\nno end\n")
    with pytest.raises(DocBlockError, match="begun but never ended"):
        read_block(doc, "x")
    with pytest.raises(DocBlockError, match="no generated block y"):
        read_block(doc, "y")
    with pytest.raises(DocBlockError, match="letters, digits"):
        write_block(doc, "bad name", "b", "c")


def test_parse_table_repeated_headers_and_ragged_rows() -> None:
    rows = parse_table("text\n| n | m | n |\n|---|:-:|---|\n| 1 | 2 | 3 |\n\nafter")
    assert rows == [{"n": "1", "m": "2", "n#2": "3"}]
    with pytest.raises(DocBlockError, match="2 cells under 3"):
        parse_table("| a | b | c |\n|---|---|---|\n| 1 | 2 |")
    with pytest.raises(DocBlockError, match="no Markdown table"):
        parse_table("just prose")


def test_commit_of_names_code_changes_not_doc_changes(tmp_path) -> None:
    import subprocess

    from planner.docblocks import commit_of

    def git(*args: str) -> None:
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    git("init", "-q")
    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "d.md").write_text("doc\n")
    git("add", ".")
    git("-c", "user.email=t@t", "-c", "user.name=t", "commit", "-qm", "c")
    head = commit_of(tmp_path)
    assert len(head) >= 7 and "+" not in head
    (tmp_path / "d.md").write_text("a figure written by a command\n")
    assert commit_of(tmp_path) == head  # the docs a command writes are not the code
    (tmp_path / "a.py").write_text("x = 2\n")
    assert commit_of(tmp_path) == head + "+changes"
    assert commit_of(tmp_path / "nowhere") == "unknown"
