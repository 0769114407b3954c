"""One-line reports of exceptions (prl_jax.errors)."""

from prl_jax.errors import first_line, said


def test_an_exception_is_said_in_one_line_even_without_a_message():
    assert said(AssertionError()) == "AssertionError: "          # str(e) == '': no line at all
    assert said(ValueError("bad plant\n  at line 3")) == "ValueError: bad plant"
    assert first_line(OSError(28, "No space left on device")) == "[Errno 28] No space left on device"
    assert first_line(RuntimeError("\nsecond")) == ""
