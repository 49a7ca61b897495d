"""Every command ends through run_command: bad input is one line and exit 2, Ctrl-C is 130,
and a bug (any other exception) still shows its traceback."""

import pytest

from fgr2r.errors import DataError, run_command


def _raise(exc):
    def action():
        raise exc
    return action


def test_bad_input_is_one_line_on_stderr_and_exit_code_2(capsys):
    code = run_command(_raise(DataError("malformed JSON", file="x.json", field="path")))
    err = capsys.readouterr().err
    assert code == 2 and err == "error: x.json: field 'path': malformed JSON\n"


def test_listed_exception_types_count_as_bad_input(capsys):
    assert run_command(_raise(FileExistsError("out/ is not empty")), FileExistsError) == 2
    assert capsys.readouterr().err == "error: out/ is not empty\n"


def test_an_unlisted_exception_is_a_bug_and_propagates():
    with pytest.raises(KeyError):
        run_command(_raise(KeyError("oops")), FileExistsError)


def test_interrupt_gives_130_and_the_given_message(capsys):
    assert run_command(_raise(KeyboardInterrupt()), interrupted="interrupted; rerun to resume") == 130
    assert capsys.readouterr().err == "interrupted; rerun to resume\n"


def test_the_actions_own_code_is_returned_and_none_is_success():
    assert run_command(lambda: None) == 0
    assert run_command(lambda: 3) == 3


def test_an_os_error_is_one_line_naming_the_file(capsys):
    """A full disk or a read-only folder is the machine refusing, not a bug: one line, code 2."""
    import errno

    assert run_command(_raise(OSError(errno.ENOSPC, "No space left on device", "out/x.json"))) == 2
    assert capsys.readouterr().err == "error: out/x.json: No space left on device\n"
    assert run_command(_raise(IsADirectoryError(errno.EISDIR, "Is a directory", "data"))) == 2
    assert capsys.readouterr().err == "error: data: is a directory, not a file\n"
