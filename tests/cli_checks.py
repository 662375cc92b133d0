"""Assertions shared by the CLI tests."""


def assert_user_error(result, *fragments):
    """A user error: exit code 2, one ``emr: error:`` line on stderr holding every fragment,
    no traceback."""
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("emr: error: "), result.stderr
    for fragment in fragments:
        assert fragment in lines[0]
    assert "Traceback" not in result.output
