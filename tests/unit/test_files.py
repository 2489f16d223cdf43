"""Outputs: written atomically, with the user's usual permissions."""


def test_outputs_get_the_users_usual_permissions(tmp_path):
    import os
    import stat

    from delta_twin.io.files import write_json, write_text

    old = os.umask(0o022)
    try:
        a = write_text(tmp_path / "report.md", "x\n")
        b = write_json(tmp_path / "summary.json", {"a": 1})
        os.umask(0o077)
        c = write_text(tmp_path / "private.md", "x\n")
    finally:
        os.umask(old)
    assert stat.S_IMODE(a.stat().st_mode) == 0o644 and stat.S_IMODE(b.stat().st_mode) == 0o644
    assert stat.S_IMODE(c.stat().st_mode) == 0o600


def test_a_folder_is_replaced_as_a_whole_or_not_at_all(tmp_path):
    import pytest

    from delta_twin.io.files import RUN_MARKER, replaced_folder

    out = tmp_path / "out"
    with replaced_folder(out, "first") as work:
        (work / "a.txt").write_text("1")
        assert not out.exists()                               # nothing under the final name until complete
    assert (out / "a.txt").read_text() == "1" and (out / RUN_MARKER).is_file()
    with pytest.raises(RuntimeError):
        with replaced_folder(out, "second") as work:
            (work / "a.txt").write_text("2")
            (work / "b.txt").write_text("2")
            raise RuntimeError("interrupted")
    assert sorted(p.name for p in out.iterdir()) == [RUN_MARKER, "a.txt"] and (out / "a.txt").read_text() == "1"
    with replaced_folder(out, "third") as work:
        (work / "c.txt").write_text("3")
    assert sorted(p.name for p in out.iterdir()) == [RUN_MARKER, "c.txt"]     # the old run is gone as a whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]                # no temporary folder left


def test_a_folder_of_someone_elses_files_is_refused(tmp_path):
    import pytest

    from delta_twin.core.errors import OutputError
    from delta_twin.io.files import replaced_folder

    (tmp_path / "mine.txt").write_text("precious")
    with pytest.raises(OutputError, match="holds files delta_twin did not write"):
        with replaced_folder(tmp_path):
            pass
    assert (tmp_path / "mine.txt").read_text() == "precious"


def test_leftovers_of_a_killed_run_are_cleaned_and_an_old_result_put_back(tmp_path):
    from delta_twin.io.files import replaced_folder

    (tmp_path / ".out.partial-abc").mkdir()                     # killed while building
    old = tmp_path / ".out.old-1-2"                              # killed between the two renames of the fallback
    old.mkdir()
    (old / "summary.json").write_text("{}")
    with replaced_folder(tmp_path / "out") as work:
        assert (tmp_path / "out" / "summary.json").is_file()    # the old result is back before the new one replaces it
        (work / "new.txt").write_text("x")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
