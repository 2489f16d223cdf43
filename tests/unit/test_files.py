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
