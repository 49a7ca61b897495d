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
