"""Fuzzing the command line's flag parsing (issue 25, item 7).

Argument lists are built from the registered commands' own flags (their choices, types and
switches) with random values — numbers at and beyond every edge, NaN and infinities, huge integers,
text with the separators the flags parse (``=``, ``,``, ``:``), empty strings. Every run exits 0, 1
or 2 (a clear refusal), never 3 (an internal error) and never with a traceback. ``--out`` lies under
a file, so that a run whose flags all pass is refused there, before any long work, and nothing is
ever written.
"""

from __future__ import annotations

import argparse
import signal

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sindyc_ev.cli import build_parser, main

SETTINGS = settings(
    max_examples=50,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
#: Seconds an example may run (a guard: every example is refused long before).
GUARD_S = 20


def _commands() -> dict[str, list[argparse.Action]]:
    """Each command's optional flags (not ``--help``, not ``--out``)."""
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {
        name: [a for a in p._actions if a.option_strings and a.dest not in ("help", "out")]
        for name, p in sub.choices.items()
    }


COMMANDS = _commands()

numbers = st.one_of(
    st.integers(-10, 10),
    st.integers(-(2**70), 2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(["0", "-0", "1e308", "1e-308", "-1", "nan", "inf", "-inf", "1" + "0" * 30, "0x10", "1,5"]),
)
texts = st.one_of(
    st.text(max_size=12),
    st.sampled_from(
        [
            "",
            "=",
            ",",
            ":",
            "a=",
            "=1",
            "x=1:",
            "x=5:1",
            "x=nan",
            "a,b",
            "..",
            "../x",
            "x.py:NAME",
            "v_mps=0.05",
            "theta_rad=1e9",
            "true",
            "linear",
            "ftp-75",
            "ftp75",
            "ref.csv",
            "ref.csv:x",
            "file.txt",
        ]
    ),
)
#: The files an example's folder holds (their names are among the values): a valid reference.
FILES = {"file.txt": "not a folder\n", "ref.csv": "t_s,theta_rad\n0,0\n2,0.5\n"}


@st.composite
def argvs(draw):
    command = draw(st.sampled_from(sorted(COMMANDS)))
    actions = COMMANDS[command]
    argv = [command]
    required = [a for a in actions if a.required]  # mostly present: the fuzz then reaches the commands' checks
    chosen = draw(st.lists(st.sampled_from(actions), max_size=5, unique_by=id)) if actions else []
    if draw(st.integers(0, 9)):
        chosen = required + [a for a in chosen if a not in required]
    for action in chosen:
        flag = draw(st.sampled_from(action.option_strings))
        if action.nargs == 0:  # a switch (store_true, count)
            argv.append(flag)
            continue
        if action.choices and draw(st.booleans()):
            value = draw(st.sampled_from(sorted(map(str, action.choices))))
        elif action.type is int:
            value = draw(st.one_of(st.integers(-3, 30), st.integers(-(2**70), 2**70), numbers).map(str))
        elif action.type is float:
            value = draw(
                st.one_of(st.floats(-1e3, 1e3), st.floats(allow_nan=True, allow_infinity=True), numbers).map(str)
            )
        else:
            value = draw(st.one_of(texts, numbers.map(str)))
        argv += [flag, value] if not value.startswith("-") else [f"{flag}={value}"]
    if draw(st.integers(0, 9)) == 0:
        argv.append(draw(st.sampled_from(["--no-such-flag", "--", "extra"])))
    return argv


class _Guard(KeyboardInterrupt):
    pass


def _guard(signum, frame):
    raise _Guard()


@pytest.mark.skipif(not hasattr(signal, "SIGALRM"), reason="uses SIGALRM as a guard")
@SETTINGS
@given(argv=argvs())
def test_random_flags_exit_cleanly(argv, tmp_path_factory, capsys, monkeypatch):
    folder = tmp_path_factory.mktemp("fuzz_cli")
    monkeypatch.chdir(folder)
    for name, text in FILES.items():
        (folder / name).write_text(text)
    has_out = any(a.dest == "out" for a in build_parser()._subparsers._group_actions[0].choices[argv[0]]._actions)
    full = argv + (["--out", str(folder / "file.txt" / "out")] if has_out else [])
    previous = signal.signal(signal.SIGALRM, _guard)
    signal.alarm(GUARD_S)
    try:
        try:
            code = main(full)
        except SystemExit as exc:  # argparse: usage and a message (2), or --help (0)
            code = exc.code
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    err = capsys.readouterr().err
    assert code in (0, 1, 2), (full, code, err)
    assert "Traceback" not in err and "internal error" not in err, (full, err)
    assert sorted(p.name for p in folder.iterdir()) == sorted(FILES), full  # nothing written
    assert (folder / "ref.csv").read_text() == FILES["ref.csv"]
