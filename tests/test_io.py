"""All-or-nothing writes (``io.atomic_write_all``) and the clean-up of the folders they made."""
from pathlib import Path

import pytest

from agf_net import io


def _write(text):
    def fn(tmp):
        Path(tmp).write_text(text)
    return fn


def _fail(tmp):
    Path(tmp).write_text("half")
    raise RuntimeError("write failed")


def test_all_written(tmp_path):
    a, b = tmp_path / "x" / "a.txt", tmp_path / "x" / "y" / "b.txt"
    io.atomic_write_all([(a, _write("A"), ""), (b, _write("B"), "")])
    assert a.read_text() == "A" and b.read_text() == "B"
    assert sorted(p.name for p in (tmp_path / "x").iterdir()) == ["a.txt", "y"]  # no temporaries left


def test_failure_leaves_nothing_new(tmp_path):
    old = tmp_path / "old.txt"
    old.write_text("before")
    deep = tmp_path / "new" / "deeper" / "b.txt"
    with pytest.raises(RuntimeError):
        io.atomic_write_all([(old, _write("after"), ""), (deep, _fail, "")])
    assert old.read_text() == "before"  # the first target was not replaced
    assert not (tmp_path / "new").exists()  # the folders made for the second are gone
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.txt"]


def test_remove_made_dirs_stops_at_foreign_content(tmp_path):
    made = [tmp_path / "a", tmp_path / "a" / "b", tmp_path / "a" / "b" / "c"]
    made[-1].mkdir(parents=True)
    (made[0] / "someone_elses.txt").write_text("keep")
    io.remove_made_dirs(made)
    assert not made[1].exists()  # c and b were empty: removed
    assert (made[0] / "someone_elses.txt").read_text() == "keep"  # a is not empty: kept


def test_directory_target_refused_first(tmp_path):
    (tmp_path / "t").mkdir()
    with pytest.raises(IsADirectoryError):
        io.atomic_write_all([(tmp_path / "f.txt", _write("F"), ""), (tmp_path / "t", _write("T"), "")])
    assert not (tmp_path / "f.txt").exists()


def test_the_shipped_interfaces_copy_is_the_contract():
    """docs/INTERFACES.md is a copy of the project's contract for users of a clone; where the
    original is present (the development checkout's ../shared/) the two must be the same."""
    root = Path(__file__).resolve().parents[1]
    original = root.parent / "shared" / "INTERFACES.md"
    copy = root / "docs" / "INTERFACES.md"
    assert copy.is_file()
    if not original.is_file():
        pytest.skip("../shared/INTERFACES.md is not beside this checkout")
    assert copy.read_text() == original.read_text()
