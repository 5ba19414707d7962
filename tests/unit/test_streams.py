"""The sff command's standard streams (``scenarios.cli.ReaderMayLeave``): a reader that leaves cuts
the output, not the command; a closed descriptor is no stream at all."""

from __future__ import annotations

import io
import os
import subprocess
import sys

from sff.scenarios.cli import ReaderMayLeave


def test_a_stream_whose_reader_left_takes_everything_silently_and_says_it_was_cut():
    reader, writer = os.pipe()
    os.close(reader)
    raw = io.TextIOWrapper(io.FileIO(writer, "w"), write_through=True)  # unbuffered: the write meets the pipe
    stream = ReaderMayLeave(raw)
    assert not stream.cut and stream.fileno() == writer  # the rest is the stream's own
    assert stream.write("the result line\n") == len("the result line\n")
    assert stream.cut
    stream.write("more\n")
    stream.flush()
    raw.close()  # what it still buffered goes to /dev/null now: no error at the end either


def test_a_command_with_its_stdout_closed_ends_with_its_own_code_and_line():
    """`sff plot /nowhere >&-`: Python has no sys.stdout then; the command's error line and code stand."""
    result = subprocess.run(["sh", "-c", f'exec "{sys.executable}" -m sff.scenarios.cli plot /nowhere/run >&-'],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    assert "/nowhere/run" in result.stderr
